# scale=tiny: sizes of every part at this scale; sections are read by each part's config via ${scale.<part>...}
name: tiny
policy:  # blockrl.policies (conf/policy/*.yaml)
  embed_dim: 32
  num_heads: 4
  mlp_hidden: 64
  head_layers: 2
