# Plain CSV: <run folder>/csv/metrics.csv and hparams.yaml.
csv:
  _target_: lightning.pytorch.loggers.CSVLogger
  name: csv
  version: ""
