//! Training: options, the trainer, checkpoints and logging.
