# Best trial 60 of study 'bayes-lrcssm-val_loss_clones_seeds234_epyc' (objective 306.770).
# Use it as a profile: python experiments/profile.py /work/main/experiments/studies/archive/2026-12-22_bayes-paper-like-clones-seeds234-rebuilt/best.yaml  or  --profile /work/main/experiments/studies/archive/2026-12-22_bayes-paper-like-clones-seeds234-rebuilt/best.yaml
finetune:
  actor_lr: 3.5761930164853522e-06
  anchor: 0.3
  critic_lr: 0.00011455080918583067
  decay: constant
  penalty: 0.0
  warmup_steps: 3000
