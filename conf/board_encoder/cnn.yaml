# The learned board encoder (src/models/board_encoder.py): convolutions over the board seen from above down to one
# feature vector per cell, then per cube one score per cell (the same weights on every cell) and a "hidden" class.
# The board's size, the cubes and the view's pixels come from data.source.
_target_: src.models.board_encoder.BoardEncoderModule
net:
  _target_: src.models.board_encoder.BoardEncoderNet
  channels: 32
optimizer:
  _target_: torch.optim.Adam
  _partial_: true
  lr: 0.001
# A cube whose best cell has a lower probability is reported unread ("ambiguous"), never guessed.
min_confidence: 0.9
# The training views only, each its own draw: moved and turned (a markers' fit off the camera's true pose by a pixel
# or two) and each colour channel scaled (src.models.board_encoder.augment). null: none.
augmentation:
  shift_px: 2.0
  turn_deg: 2.0
  gain: 0.15
