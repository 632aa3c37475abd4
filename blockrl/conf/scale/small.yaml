# scale=small: sizes of every part at this scale; sections are read by each part's config via ${scale.<part>...}
name: small
policy:  # blockrl.policies (conf/policy/*.yaml)
  embed_dim: 64
  num_heads: 4
  mlp_hidden: 128
  head_layers: 3
dataset:  # blockrl.data (conf/dataset/*.yaml): scenes per part, image size, views per scene
  image_size: 64
  chunk_size: 64
  franka3d: {num_train: 3000, num_test: 100, num_views: 6}
  clevr3d: {num_train: 3000, num_test: 200, num_views: 6}
