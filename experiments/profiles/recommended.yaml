# The recommended recipe, the best measured (docs/results.md): paper-like clones (8 epochs of behaviour cloning,
# the epoch of lowest validation loss, which drive about as badly as the paper's pretrained models), then RTRRL
# with trial 35 of the Bayesian study bayes-lrcssm-val_loss_clones_seeds234 (the capped_shaped profile: the
# behaviour policy's sigma capped at 0.1, Adam, the critic alone for 3000 steps, potential-based tile shaping)
# and AR(1) exploration noise rho 0.8; each seed fine-tunes on its own track.
pretrain: {epochs: 8, keep_best: true, select_by: val_loss}
env: {tile_shaping: true, track_per_seed: true}
finetune: {sigma_max: 0.1, adam: true, delay_steps: 3000, actor_lr: 2.539517302813008e-06,
           critic_lr: 5.1847588574494535e-05, penalty: 0.0, warmup_steps: 3000, decay: cosine, anchor: 0.3,
           noise_correlation: 0.8}
