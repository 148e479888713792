# @package _global_
# Table 6 (Maqueda et al. 2018): the whole dataset; grayscale baselines (Bojarski et al. / PilotNet, CNN-LSTM after
# Xu et al.) against ResNet18 and ResNet50 (ImageNet and random init) on events at T = 50 ms. The rows are not a
# grid of config groups, so the sweep runs over `arm`: each arm (conf/arm/) overrides a model, an input and an init.
defaults:
  - _table
  - _self_
  - override /subset: all

modality:
  window_ms: 50

hydra:
  sweeper:
    params:
      +arm: bojarski,cnn_lstm,resnet18,resnet50_imagenet,resnet50_random
      seed: 0

table:
  name: table6
  title: The whole dataset, grayscale baselines against event-based ResNets
  row: ${arm.name}
  column: all
  row_header: Architecture
  rows:
    - {key: bojarski, label: "Bojarski et al. [15]", input: Grayscale}
    - {key: cnn_lstm, label: "CNN-LSTM [9]", input: Grayscale}
    - {key: resnet18, label: "(Ours) ResNet18", input: Events}
    - {key: resnet50_imagenet, label: "(Ours) ResNet50 (ImageNet init)", input: Events}
    - {key: resnet50_random, label: "(Ours) ResNet50 (Random init)", input: Events}
  columns:
    - {key: all, label: Whole dataset}
  paper:  # [EVA, RMSE in degrees] from the paper's Table 6
    bojarski: {all: [0.161, 9.02]}
    cnn_lstm: {all: [0.300, 8.19]}
    resnet18: {all: [0.783, 4.58]}
    resnet50_imagenet: {all: [0.826, 4.10]}
    resnet50_random: {all: [0.800, 4.40]}
