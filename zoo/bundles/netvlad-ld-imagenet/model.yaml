format: semloc-zoo-model/1
name: netvlad-ld-imagenet
task: place_recognition
class: PlaceRecognitionNet
architecture:
  backbone: mobilenet_v2
  num_clusters: 64
  normalize_input: true
  pca_dim: null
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
  dim: 20480
  normalisation: l2
pca: null
weights:
  file: weights.safetensors
  dtype: float16
  parameters: 1852736
  sha256: 5075b05cc359a915e082db36a93175fb88577e519f39d023a8d20af504465e0f
source:
  builder: scripts/build_real_zoo.py
created_with: semloc 0.1.0
