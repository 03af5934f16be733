# Root of `python -m fourd.pipeline.preprocess`: generate (synthetic data only, when its folder is empty),
# preprocess into the cache, write the split and a preview strip into the run folder.
defaults:
  - preprocess_schema
  - paths: default           # where data and run folders live, whatever the working directory (conf/paths/)
  - dataset: synthetic
  - _self_

output_dir: ${paths.output_dir}
verbose: false            # true: every warning of the libraries, unfiltered (fourd/pipeline/quiet.py)

hydra:
  run:
    dir: ${output_dir}/preprocess/${dataset.name}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: ${output_dir}/multirun/preprocess/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra:job.num}
