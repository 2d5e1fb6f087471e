# CarRacing pipeline: demos -> pretrain (cell x seed) -> evaluate -> fine-tune -> evaluate -> shift, PPO baseline
# -> evaluate -> report;
# LineTracking (lt_*): the same stages on the simulated RoboRacer, plus the steering + sun shift.
# Profiles: python experiments/profile.py smoke|paper, then dvc repro.
# check_params runs first: every stage depends on its params.ok, so a bad params.yaml stops `dvc repro` before DVC
# deletes any stage's outputs; it also says how long the whole pipeline takes on this profile.
stages:
  check_params:
    cmd: python experiments/check.py
    deps: [params.yaml, experiments/check.py, experiments/estimate.py, rtrrl/config.py]
    outs: [params.ok]

  demos:
    cmd: python experiments/stage.py demos
    deps: [params.ok, experiments/stage.py, experiments/demos.py, rtrrl/envs, rtrrl/data]
    params: [demos]
    outs: [data/carracing/demos]

  pretrain:
    matrix:
      cell: ${cells}
      seed: ${seeds}
    cmd: python experiments/stage.py pretrain --cell ${item.cell} --seed ${item.seed}
    deps: [params.ok, data/carracing/demos, experiments/pretrain.py, rtrrl]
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
      - params.ok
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
      - params.ok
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
      - params.ok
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
    deps:  # it goes on from the fine-tuning run where that run ends before the shift
      - params.ok
      - checkpoints/pretrain/${item.cell}_${item.seed}.eqx
      - runs/finetune/${item.cell}_${item.seed}
      - experiments/finetune.py
    params: [env, finetune, shift]
    outs:
      - runs/shift/${item.cell}_${item.seed}
    metrics:
      - metrics/shift/${item.cell}_${item.seed}.json:
          cache: false

  ppo:
    matrix:
      cell: ${cells}
      seed: ${seeds}
    cmd: python experiments/stage.py ppo --cell ${item.cell} --seed ${item.seed}
    deps:
      - params.ok
      - checkpoints/pretrain/${item.cell}_${item.seed}.eqx
      - experiments/finetune.py
    params: [env, finetune, ppo]
    outs:
      - runs/ppo/${item.cell}_${item.seed}
    metrics:
      - metrics/ppo/${item.cell}_${item.seed}.json:
          cache: false

  evaluate_ppo:
    matrix:
      cell: ${cells}
      seed: ${seeds}
    cmd: python experiments/stage.py evaluate --model ppo --cell ${item.cell} --seed ${item.seed}
    deps:
      - params.ok
      - runs/ppo/${item.cell}_${item.seed}
      - experiments/evaluate.py
    params: [env]
    outs:
      - runs/eval_ppo/${item.cell}_${item.seed}.npz
    metrics:
      - metrics/eval_ppo/${item.cell}_${item.seed}.json:
          cache: false

  lt_demos:
    cmd: python experiments/stage.py --task linetracking demos
    deps: [params.ok, experiments/stage.py, experiments/demos.py, rtrrl/envs, rtrrl/data, rtrrl/logs]
    params: [demos.driver_seed, linetracking]
    outs: [data/linetracking/demos]

  lt_pretrain:
    matrix:
      cell: ${linetracking.cells}
      seed: ${seeds}
    cmd: python experiments/stage.py --task linetracking pretrain --cell ${item.cell} --seed ${item.seed}
    deps: [params.ok, data/linetracking/demos, experiments/pretrain.py, rtrrl]
    params: [model, pretrain]
    outs:
      - checkpoints/linetracking/pretrain/${item.cell}_${item.seed}.eqx
    plots:
      - metrics/linetracking/pretrain/${item.cell}_${item.seed}.json:
          cache: false
          x: epoch
          y: val_loss

  lt_evaluate_pretrained:
    matrix:
      cell: ${linetracking.cells}
      seed: ${seeds}
    cmd: python experiments/stage.py --task linetracking evaluate --model pretrained --cell ${item.cell} --seed ${item.seed}
    deps:
      - params.ok
      - checkpoints/linetracking/pretrain/${item.cell}_${item.seed}.eqx
      - experiments/evaluate.py
    params: [linetracking]
    outs:
      - runs/linetracking/eval_pretrained/${item.cell}_${item.seed}.npz
      - runs/linetracking/eval_pretrained/${item.cell}_${item.seed}.mcap
    metrics:
      - metrics/linetracking/eval_pretrained/${item.cell}_${item.seed}.json:
          cache: false

  lt_finetune:
    matrix:
      cell: ${linetracking.finetune_cells}
      seed: ${seeds}
    cmd: python experiments/stage.py --task linetracking finetune --cell ${item.cell} --seed ${item.seed}
    deps:
      - params.ok
      - checkpoints/linetracking/pretrain/${item.cell}_${item.seed}.eqx
      - experiments/finetune.py
    params: [linetracking, finetune]
    outs:
      - runs/linetracking/finetune/${item.cell}_${item.seed}
    metrics:
      - metrics/linetracking/finetune/${item.cell}_${item.seed}.json:
          cache: false

  lt_evaluate_finetuned:
    matrix:
      cell: ${linetracking.finetune_cells}
      seed: ${seeds}
    cmd: python experiments/stage.py --task linetracking evaluate --model finetuned --cell ${item.cell} --seed ${item.seed}
    deps:
      - params.ok
      - runs/linetracking/finetune/${item.cell}_${item.seed}
      - experiments/evaluate.py
    params: [linetracking]
    outs:
      - runs/linetracking/eval_finetuned/${item.cell}_${item.seed}.npz
      - runs/linetracking/eval_finetuned/${item.cell}_${item.seed}.mcap
    metrics:
      - metrics/linetracking/eval_finetuned/${item.cell}_${item.seed}.json:
          cache: false

  lt_shift:
    matrix:
      cell: ${linetracking.shift_cells}
      seed: ${seeds}
      kind: [shift, shift_sun]
    cmd: python experiments/stage.py --task linetracking ${item.kind} --cell ${item.cell} --seed ${item.seed}
    deps:
      - params.ok
      - checkpoints/linetracking/pretrain/${item.cell}_${item.seed}.eqx
      - experiments/finetune.py
    params: [linetracking, finetune]
    outs:
      - runs/linetracking/${item.kind}/${item.cell}_${item.seed}
    metrics:
      - metrics/linetracking/${item.kind}/${item.cell}_${item.seed}.json:
          cache: false

  report:
    cmd: python reports/make_report.py
    deps: [params.ok, reports/make_report.py, reports/hyperparameters.py, reports/centreline_table.py, experiments/studies/archive, metrics, runs, checkpoints,
           data/carracing/demos, data/linetracking/demos]
    params: [cells, seeds, linetracking.cells, linetracking.finetune_cells, linetracking.shift_cells]
    outs:
      - reports/carracing:
          cache: false
      - reports/linetracking:
          cache: false
      - reports/sweeps:
          cache: false
      - reports/report.md:
          cache: false
      - reports/report.html:
          cache: false
