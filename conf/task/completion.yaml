# 4D completion: 17 frames x 300 noisy points tracked over time (batch key `input_points`) -> MeshSequence.
name: completion
condition: point_trajectories
input_key: input_points
