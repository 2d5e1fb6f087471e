# Best trial 2 of study 'bayes-lrcssm-val_loss_clones' (objective -9.384).
# Use it as a profile: python experiments/profile.py /work/main/experiments/studies/archive/2026-12-21_bayes-paper-like-clones-seeds012/best.yaml  or  --profile /work/main/experiments/studies/archive/2026-12-21_bayes-paper-like-clones-seeds012/best.yaml
finetune:
  actor_lr: 3.146730406166004e-05
  anchor: 1.0
  critic_lr: 0.002160082074140205
  decay: cosine
  penalty: 0.01
  warmup_steps: 1000
