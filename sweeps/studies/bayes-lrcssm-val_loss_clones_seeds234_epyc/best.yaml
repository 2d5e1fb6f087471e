# Best trial 35 of study 'bayes-lrcssm-val_loss_clones_seeds234_epyc' (objective 206.779).
# Use it as a profile: python experiments/profile.py /work/main/sweeps/studies/bayes-lrcssm-val_loss_clones_seeds234_epyc/best.yaml  or  --profile /work/main/sweeps/studies/bayes-lrcssm-val_loss_clones_seeds234_epyc/best.yaml
finetune:
  actor_lr: 2.539517302813008e-06
  anchor: 0.3
  critic_lr: 5.1847588574494535e-05
  decay: cosine
  penalty: 0.0
  warmup_steps: 3000
