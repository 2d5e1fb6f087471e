# Best trial 10 of study 'bayes-lrcssm-val_loss_clones_seeds234' (objective 230.174).
# Use it as a profile: python experiments/profile.py /work/main/sweeps/studies/bayes-lrcssm-val_loss_clones_seeds234/best.yaml  or  --profile /work/main/sweeps/studies/bayes-lrcssm-val_loss_clones_seeds234/best.yaml
finetune:
  actor_lr: 4.871454545414106e-05
  anchor: 1.0
  critic_lr: 0.0001924303499305709
  decay: exponential
  penalty: 0.0
  warmup_steps: 1000
