"""Training: frame pairs from a store, augmentation, the losses, validation, the run log, several processes, the
learning-rate schedule, the checks of a run, and the trainer's loop.
"""
