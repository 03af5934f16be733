# Where fourd reads and writes, whatever the working directory (python /elsewhere/train.py writes here too).
# Each folder can be moved by an environment variable, set in the shell or in <project>/.env (read at start-up;
# a variable already set wins), or by a line in conf/local/default.yaml (paths.data_dir: /big/disk/fourd).
# the project: the folder holding pyproject.toml and conf/ (fourd.config.project_root; $FOURD_ROOT overrides it)
root_dir: ${fourd.root:}
# datasets and their caches: data/synthetic, data/cache/<dataset>/, ... ($FOURD_DATA_DIR)
data_dir: ${oc.env:FOURD_DATA_DIR,${paths.root_dir}/data}
# run folders: <output_dir>/<run_name>/<time>/ ($FOURD_OUTPUT_DIR)
output_dir: ${oc.env:FOURD_OUTPUT_DIR,${paths.root_dir}/outputs}
