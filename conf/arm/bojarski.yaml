# @package _global_
# Table 6 arm 'bojarski': pilotnet on grayscale input, random init.
defaults:
  - override /model: pilotnet
  - override /modality: grayscale
  - override /init: random

arm:
  name: bojarski
