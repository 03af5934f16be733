"""Checkpoints in, results out: training runs, stage-1 encoding / decoding, generation, retargeting, completion."""
