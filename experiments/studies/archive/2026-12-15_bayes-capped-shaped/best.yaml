# Best trial 36 of study 'bayes-lrcssm-capped_shaped' (objective 637.275).
# Use it as a profile: python experiments/profile.py /work/main/experiments/studies/archive/2026-12-15_bayes-capped-shaped/best.yaml  or  --profile /work/main/experiments/studies/archive/2026-12-15_bayes-capped-shaped/best.yaml
finetune:
  actor_lr: 1.410678208241065e-06
  critic_lr: 0.0009309364192755314
  decay: linear
  penalty: 0.0
  warmup_steps: 3000
