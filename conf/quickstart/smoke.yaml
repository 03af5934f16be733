# The smoke run:  python -m fourd.pipeline.quickstart experiment=smoke
# The whole quickstart (conf/quickstart.yaml: the same stages and settings, every output: the SDF, the deformation,
# the latent diffusion, samples in every export format, the point-cloud-conditional stage and its samples, the
# retargeting example, the gallery index.html) in about a minute on 2 cores, to see the whole path before the
# half-hour run: each stage gets smoke=tiny (tiny networks and epochs: conf/smoke/tiny.yaml) on the synthetic
# generator's tiny preset (conf/dataset/synthetic_tiny.yaml, its own data folder). It writes
# <paths.output_dir>/smoke/<time>/. The samples of networks this small are blobs: the run shows the path works,
# not what the method makes.
run_name: smoke
progress_lines: 5
dataset: synthetic_tiny
common:                # the quickstart's, less its 2 threads (smoke=tiny runs one: conf/smoke/common/tiny_common.yaml)
  - trainer.progress_bar=false
  - print_config=false
  - smoke=tiny
samples:
  num_samples: 2
  num_frames: 8
  resolution: 32
conditional:
  num_conditions: 2
  num_frames: 8
  resolution: 32
retarget:
  motion: biped000_run                      # test items of the tiny preset (seed 0)
  shapes: [biped000_idle, snake000_coil]
  resolution: 32
