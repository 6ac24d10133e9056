# The learned board encoder (src/models/board_encoder.py): four convolutions (three strided) over the frame and two
# coordinate channels, then per cube a linear layer to the grid's cells and a "hidden" class.
_target_: src.models.board_encoder.BoardEncoderModule
net:
  _target_: src.models.board_encoder.BoardEncoderNet
  channels: 32
  maps: 8
optimizer:
  _target_: torch.optim.Adam
  _partial_: true
  lr: 0.001
# A cube whose best cell has a lower probability is reported unread ("ambiguous"), never guessed.
min_confidence: 0.9
