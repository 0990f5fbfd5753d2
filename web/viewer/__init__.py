"""`animgan view`: the data-set and run viewer (clip table over the shards, 3D player, retargeting review, lineage, runs)."""
