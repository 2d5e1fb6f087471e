# Best trial 2 of study 'bayes-lrcssm-capped_shaped' (objective 616.079, on top of profile capped_shaped).
# Use it as a profile: python experiments/profile.py /work/main/sweeps/studies/bayes-lrcssm-capped_shaped/best.yaml
finetune:
  actor_lr: 2.263722969739546e-07
  critic_lr: 0.0008313101133778736
  decay: exponential
  penalty: 0.01
  warmup_steps: 3000
