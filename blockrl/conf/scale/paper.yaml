# scale=paper: sizes of every part at this scale; sections are read by each part's config via ${scale.<part>...}
name: paper
policy:  # blockrl.policies (conf/policy/*.yaml): ECRL / paper sizes
  embed_dim: 64
  num_heads: 8
  mlp_hidden: 256
  head_layers: 3
dataset:  # blockrl.data (conf/dataset/*.yaml): the paper's App. A.2 sizes
  image_size: 128
  chunk_size: 256
  franka3d: {num_train: 30000, num_test: 200, num_views: 6}
  clevr3d: {num_train: 20000, num_test: 1000, num_views: 6}
