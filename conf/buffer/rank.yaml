# The paper's rank-based prioritized replay (Eq. 17, Table 2's alpha and offset).
defaults:
  - buffer_schema
sampler: rank
alpha: 0.6
offset: 0.442
