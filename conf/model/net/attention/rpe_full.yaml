# QCNet-style RPE over every key (no neighbour limit): O(N^2) memory; the efficiency-figure row.
defaults:
  - rpe
  - _self_

k_neighbours: null
