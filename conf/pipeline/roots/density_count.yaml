# RootFinder roots with the count taken from the density integral (beyond the paper).
defaults:
  - density
  - _self_
name: density_count
