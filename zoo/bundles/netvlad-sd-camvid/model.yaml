format: semloc-zoo-model/1
name: netvlad-sd-camvid
task: place_recognition
class: PlaceRecognitionNet
architecture:
  backbone: mobilenet_v2
  num_clusters: 64
  normalize_input: true
  pca_dim: null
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
  dim: 20480
  normalisation: l2
pca: null
weights:
  file: weights.safetensors
  dtype: float16
  parameters: 1852736
  sha256: 919c45028309ffdb6c37e9d4ca1d0ccd8f2db853aba3456fb70991959d31861d
source:
  builder: scripts/build_real_zoo.py
created_with: semloc 0.1.0
