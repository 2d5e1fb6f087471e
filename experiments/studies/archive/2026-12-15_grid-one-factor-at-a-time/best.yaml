# Best trial 7 of study 'grid-ofat-lrcssm-capped_shaped' (objective 612.871, on top of profile capped_shaped).
# Use it as a profile: python experiments/profile.py /work/main/experiments/studies/archive/2026-12-15_grid-one-factor-at-a-time/best.yaml
finetune:
  actor_lr: 3.0e-06
  critic_lr: 0.0001
  entropy: 0.001
  penalty: 1.0e-05
  warmup_steps: 0
