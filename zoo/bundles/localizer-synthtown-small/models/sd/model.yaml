format: semloc-zoo-model/1
name: netvlad-sd-synthtown-small
task: place_recognition
class: PlaceRecognitionNet
architecture:
  backbone: mobilenet_v2_stage5
  num_clusters: 16
  normalize_input: true
  pca_dim: 256
  pca_whiten: true
input:
  modality: segmentation
  image_size:
  - 120
  - 160
  resize: nearest
  value_range:
  - 0.0
  - 1.0
  normalisation:
    mean:
    - 0.485
    - 0.456
    - 0.406
    std:
    - 0.229
    - 0.224
    - 0.225
    applied: inside the network
descriptor:
  kind: netvlad
  dim: 256
  normalisation: l2
pca:
  input_dim: 1536
  dim: 256
  whiten: true
weights:
  file: weights.safetensors
  dtype: float16
  parameters: 545616
  sha256: c7a92fd2527b3294b2697857bb1a0f7eee990cba6bd25ee1196b5dc2137c0e21
source:
  checkpoint: netvlad-sd-synthtown-small.ckpt
  checkpoint_sha256: 9c4055a9a54e77c36e3945e92daef67a0b46a84ccaa76bdefc91346cace33acb
  lightning_class: semloc.tasks.place_recognition.PlaceRecognitionModule
  epoch: 0
  global_step: 79
created_with: semloc 0.1.0
