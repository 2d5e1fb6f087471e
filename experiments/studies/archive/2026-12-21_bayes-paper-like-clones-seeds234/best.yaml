# Best trial 29 of study 'bayes-lrcssm-val_loss_clones_seeds234' (objective 253.862).
# Use it as a profile: python experiments/profile.py /work/main/experiments/studies/archive/2026-12-21_bayes-paper-like-clones-seeds234/best.yaml  or  --profile /work/main/experiments/studies/archive/2026-12-21_bayes-paper-like-clones-seeds234/best.yaml
finetune:
  actor_lr: 1.651110625664865e-06
  anchor: 0.0
  critic_lr: 9.668030563348827e-05
  decay: exponential
  penalty: 0.01
  warmup_steps: 3000
