"""Target-oriented manipulation (paper Sec. III-C, III-D, V-B, V-C): mesh groups, querying lists,
dual-arm grasp-hang-and-flip and single-arm drag policies, baselines, trials and Fig. 5."""
