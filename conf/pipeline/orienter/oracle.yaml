# Upper bound: the direction of the nearest ground-truth fiber segment (needs ground-truth fibers).
name: oracle
params:
  candidates: 8       # nearest segment midpoints compared by exact point-segment distance
