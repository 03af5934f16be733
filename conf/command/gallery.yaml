# A gallery page for a run folder: <run>/index.html plays every sequence (drag to turn, click then scroll to zoom)
# beside what it is compared with, with its frame strip and metrics, the run's summary, config and TensorBoard
# command. It works from file:// with no network (the viewer, three.js, ships in fourd/gallery/viewer/).
#   python evaluate.py command=gallery command.run=outputs/evaluate-sample/<time>
# Run folders: the quickstart's and those of command=sample, generation_metrics, retarget and completion.
name: gallery
run: ???                  # the run folder
out: null                 # where index.html and gallery/ go; null: the run folder itself
# where comparison items (ground truth, condition points, retargeting sources) are read from:
# run (the dataset config the run recorded: .hydra/config.yaml, or a quickstart stage's config.yaml) |
# config (this command's dataset=...). Only an existing preprocessed cache is read; nothing is generated.
dataset_source: run
strip_frames: 6           # frames of the PNG strips the gallery renders where the run wrote none
strip_size: 160           # pixels per frame of those strips
fps: 10                   # frame rate of point sequences and of meshes the gallery writes (the run's GLBs keep theirs)
live_models: 48           # models kept loaded at once; beyond this the models of cards farthest off screen are freed
parallel_loads: 2         # model scripts read at once (nearest the screen first)
preload_margin: 600       # pixels: a card's models load when it comes this near the screen
point_size: 0.015         # point diameter, as a fraction of the card's largest sequence radius
fov: 35                   # vertical field of view of each card's camera, degrees
camera_direction: [1.0, 0.55, 1.6]   # where the camera starts, from the centre (+y up)
margin: 1.15              # camera distance over the distance that just fits the card's largest sequence
max_pixel_ratio: 2        # cap on the device pixel ratio the page renders at
antialias: auto           # multisampled edges: true | false | auto (on, unless WebGL runs in software, e.g.
                          # headless Chromium's SwiftShader, where it costs most)
colors:                   # colour of each view role
  default: "#9fb3d9"
  sample: "#8fb0e0"       # a generated sample
  result: "#8fb0e0"       # a retargeted or completed sequence
  train: "#e0a86f"        # the nearest training sequence
  condition: "#3f9c5a"    # condition points
  truth: "#b9b9b9"        # ground truth
  input: "#3f9c5a"        # completion input points
  motion: "#b59ad6"       # the source motion of retargeting
  shape: "#d8c08f"        # the target shape of retargeting
