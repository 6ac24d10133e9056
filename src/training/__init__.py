"""The training run behind train.py: validation, resume, Lightning callbacks, checkpoint I/O."""
