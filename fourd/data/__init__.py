"""Data: dataset formats, the synthetic generator, preprocessing + cache, the shared DataModule."""
