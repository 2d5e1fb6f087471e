# CarRacing pipeline: demos -> pretrain (cell x seed) -> evaluate -> fine-tune -> evaluate -> shift -> report.
# Profiles: python experiments/profile.py smoke|paper, then dvc repro.
stages:
  demos:
    cmd: python experiments/stage.py demos
    deps: [experiments/stage.py, experiments/demos.py, rtrrl/envs, rtrrl/data]
    params: [demos]
    outs: [data/carracing/demos]

  pretrain:
    matrix:
      cell: ${cells}
      seed: ${seeds}
    cmd: python experiments/stage.py pretrain --cell ${item.cell} --seed ${item.seed}
    deps: [data/carracing/demos, experiments/pretrain.py, rtrrl]
    params: [model, pretrain]
    outs:
      - checkpoints/pretrain/${item.cell}_${item.seed}.eqx
    plots:
      - metrics/pretrain/${item.cell}_${item.seed}.json:
          cache: false
          x: epoch
          y: val_loss

  evaluate_pretrained:
    matrix:
      cell: ${cells}
      seed: ${seeds}
    cmd: python experiments/stage.py evaluate --model pretrained --cell ${item.cell} --seed ${item.seed}
    deps:
      - checkpoints/pretrain/${item.cell}_${item.seed}.eqx
      - experiments/evaluate.py
    params: [env]
    outs:
      - runs/eval_pretrained/${item.cell}_${item.seed}.npz
    metrics:
      - metrics/eval_pretrained/${item.cell}_${item.seed}.json:
          cache: false

  finetune:
    matrix:
      cell: ${cells}
      seed: ${seeds}
    cmd: python experiments/stage.py finetune --cell ${item.cell} --seed ${item.seed}
    deps:
      - checkpoints/pretrain/${item.cell}_${item.seed}.eqx
      - experiments/finetune.py
    params: [env, finetune]
    outs:
      - runs/finetune/${item.cell}_${item.seed}
    metrics:
      - metrics/finetune/${item.cell}_${item.seed}.json:
          cache: false

  evaluate_finetuned:
    matrix:
      cell: ${cells}
      seed: ${seeds}
    cmd: python experiments/stage.py evaluate --model finetuned --cell ${item.cell} --seed ${item.seed}
    deps:
      - runs/finetune/${item.cell}_${item.seed}
      - experiments/evaluate.py
    params: [env]
    outs:
      - runs/eval_finetuned/${item.cell}_${item.seed}.npz
    metrics:
      - metrics/eval_finetuned/${item.cell}_${item.seed}.json:
          cache: false

  shift:
    matrix:
      cell: ${cells}
      seed: ${seeds}
    cmd: python experiments/stage.py shift --cell ${item.cell} --seed ${item.seed}
    deps:
      - checkpoints/pretrain/${item.cell}_${item.seed}.eqx
      - experiments/finetune.py
    params: [env, finetune, shift]
    outs:
      - runs/shift/${item.cell}_${item.seed}
    metrics:
      - metrics/shift/${item.cell}_${item.seed}.json:
          cache: false

  report:
    cmd: python reports/make_report.py
    deps: [reports/make_report.py, metrics, runs, checkpoints/pretrain, data/carracing/demos]
    params: [cells, seeds]
    outs:
      - reports/carracing:
          cache: false
      - reports/report.md:
          cache: false
