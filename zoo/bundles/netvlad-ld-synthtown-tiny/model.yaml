format: semloc-zoo-model/1
name: netvlad-ld-synthtown-tiny
task: place_recognition
class: PlaceRecognitionNet
architecture:
  backbone: mobilenet_v2_stage5
  num_clusters: 8
  normalize_input: true
  pca_dim: null
  pca_whiten: true
input:
  modality: rgb
  image_size:
  - 72
  - 96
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
  dim: 768
  normalisation: l2
pca: null
weights:
  file: weights.safetensors
  dtype: float16
  parameters: 544072
  sha256: ef67897a8a8c3b8cf97ec299a4b63d2b86057847ce6ab49abfb36816c015c301
source:
  checkpoint: best-epoch=00.ckpt
  checkpoint_sha256: 29a572b1a62f68abc31ea3c00f6017ac4376cfd16ac48d12433ca594536f435c
  lightning_class: semloc.tasks.place_recognition.PlaceRecognitionModule
  epoch: 0
  global_step: 2
created_with: semloc 0.1.0
