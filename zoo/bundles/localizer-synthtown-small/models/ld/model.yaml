format: semloc-zoo-model/1
name: netvlad-ld-synthtown-small
task: place_recognition
class: PlaceRecognitionNet
architecture:
  backbone: mobilenet_v2_stage5
  num_clusters: 16
  normalize_input: true
  pca_dim: 256
  pca_whiten: true
input:
  modality: rgb
  image_size:
  - 120
  - 160
  resize: bilinear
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
  sha256: 8ba51ebbbcba24e03d6c7a766d7d76c2db1d17e59037d231f342d30f125a10c7
source:
  checkpoint: netvlad-ld-synthtown-small.ckpt
  checkpoint_sha256: fef6e1446e671b2c64b7eb47c71982a9527cc6d54ddec06e3cc3e728ecc57597
  lightning_class: semloc.tasks.place_recognition.PlaceRecognitionModule
  epoch: 0
  global_step: 79
created_with: semloc 0.1.0
