# @package _global_
# Train and validate on the same first batch over and over (a model that cannot overfit it has a bug).
trainer:
  limit_train_batches: 1
  limit_val_batches: 1
  max_epochs: 200
