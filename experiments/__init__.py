"""The product's commands: `python experiments/NAME.py --help` (demos, pretrain, evaluate, finetune, the DVC stage,
profiles and the two-core pipeline runner). Research studies live in `experiments.studies`."""
