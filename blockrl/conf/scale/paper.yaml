# scale=paper: sizes of every part at this scale; sections are read by each part's config via ${scale.<part>...}
name: paper
