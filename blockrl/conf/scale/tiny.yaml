# scale=tiny: sizes of every part at this scale; sections are read by each part's config via ${scale.<part>...}
name: tiny
policy:  # blockrl.policies (conf/policy/*.yaml)
  embed_dim: 32
  num_heads: 4
  mlp_hidden: 64
  head_layers: 2
dataset:  # blockrl.data (conf/dataset/*.yaml): scenes per part, image size, views per scene
  image_size: 32
  chunk_size: 16
  franka3d: {num_train: 24, num_test: 8, num_views: 6}
  clevr3d: {num_train: 24, num_test: 8, num_views: 6}
