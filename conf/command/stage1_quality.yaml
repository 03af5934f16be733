# What a trained pair of stage-1 checkpoints reconstructs on held-out sequences (fourd/eval/stage1_quality.py):
# frame-0 IoU and Chamfer-L1 of the decoded mesh, the correspondence error of the skinned ground-truth mesh beside
# holding it still (and on the sequences that stay in place), and the skinning parts in use.
#   python evaluate.py command=stage1_quality command.sdf=<run or .ckpt> command.deformation=<run or .ckpt>
# Writes stage1_quality.json (with every item's figures) and stage1_quality.md (the table) to the run folder.
name: stage1_quality
sdf: ???                  # stage-1 SDF run folder or .ckpt
deformation: ???          # stage-1 deformation run folder or .ckpt
prefer: best              # in a run folder: best | last
dataset_source: checkpoint  # the test items of: checkpoint (the deformation run's dataset) | config (dataset=...)
split: sequence           # sequence (the cached split: seen identities, other motions) | identity (unseen identities)
pick: first               # the items: first (the split's first) | spread (spread evenly over the split)
count: 12                 # test items measured
resolution: 128           # marching-cubes grid of the frame-0 extraction
chamfer_points: 10000     # surface points per mesh for Chamfer-L1
in_place: 0.15            # an in-place sequence's root travels at most this share of its frame-0 box diagonal
