# CNN-LSTM after Xu et al. 2017 without the segmentation loss, Table 6 baseline on grayscale.
defaults:
  - /schema/model@_here_  # types and ranges: evsteer/schema.py
  - _self_

name: cnn_lstm
imagenet: false             # random init only
min_input_px: 61            # its unpadded convolutions need at least 61 x 61 pixels
sequence_length: 5          # consecutive windows per sample, the last one being the sample's own (open choice)
net:
  _target_: evsteer.models.CNNLSTM
  hidden_size: 64
  batch_norm: true          # after each convolution: without it 150 cpu-recipe steps stay near a constant output
