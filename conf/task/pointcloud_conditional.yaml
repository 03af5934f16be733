# Generation conditioned on the 2,048 surface points of frame 0 (batch key `condition_points`).
name: pointcloud_conditional
condition: pointcloud
