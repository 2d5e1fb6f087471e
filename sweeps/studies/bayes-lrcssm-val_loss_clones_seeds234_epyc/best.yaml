# Best trial 2 of study 'bayes-lrcssm-val_loss_clones_seeds234_epyc' (objective -23.620).
# Use it as a profile: python experiments/profile.py /work/main/sweeps/studies/bayes-lrcssm-val_loss_clones_seeds234_epyc/best.yaml  or  --profile /work/main/sweeps/studies/bayes-lrcssm-val_loss_clones_seeds234_epyc/best.yaml
finetune:
  actor_lr: 3.146730406166004e-05
  anchor: 1.0
  critic_lr: 0.002160082074140205
  decay: cosine
  penalty: 0.01
  warmup_steps: 1000
