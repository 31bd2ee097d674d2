"""Training: frame pairs from a store, augmentation, the losses, validation, the run log, several processes, and the
trainer's loop.
"""
