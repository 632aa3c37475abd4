# scale=paper: sizes of every part at this scale; sections are read by each part's config via ${scale.<part>...}
name: paper
policy:  # blockrl.policies (conf/policy/*.yaml): ECRL / paper sizes
  embed_dim: 64
  num_heads: 8
  mlp_hidden: 256
  head_layers: 3
