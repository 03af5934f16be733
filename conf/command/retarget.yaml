# Motion retargeting: animate shape(s) with one motion through the stage-1 deformation representation.
# Sources: a dataset item name (e.g. quadruped003_walk), sample:<index> of a command=sample run (samples_dir),
# a sequence .npz (vertices, faces); shape may also be a mesh file (.obj/.ply/.off/.stl/.glb).
name: retarget
sdf: null                 # stage-1 SDF run folder or .ckpt (only needed for shape latents; kept for provenance)
deformation: ???          # stage-1 deformation run folder or .ckpt
prefer: best              # in a run folder: best | last
shape: ???                # one source or a list of sources: each gets the motion
motion: ???               # one source with motion (item name, sample:<index>, sequence .npz)
samples_dir: null         # a command=sample run folder, for sample:<index>
samples_subdir: samples   # its exports folder
motion_from_latent: true  # a generated motion: use its stored motion latent instead of re-encoding its vertices
num_frames: null          # output frames; null: the motion sequence's frame count
motion_frames: null       # frames the motion is resampled to before encoding; null: the deformation run's num_frames
motion_points: 4096       # vertices subsampled (same in every frame) to encode a motion sequence
resolution: 128           # mesh extraction for shape latents
normalize: null           # map the shape into the training cube and back: null = only for mesh files
box_size: 0.9             # that cube's fitted box side (preprocess.box_size)
dataset_source: config    # item names from: config (evaluate's dataset=...) | checkpoint (the deformation run's dataset)
seed: 0
formats: [glb, obj, anime, npz]
subdir: retarget          # exports go to <run folder>/<subdir>/
fps: 10
preview_frames: 6
preview_size: 160
