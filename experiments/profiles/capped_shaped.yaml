# Session 8's fine-tuning regime (docs/finetuning-notebook.md, "Session 8"): the behaviour policy's σ capped at 0.1 (the clones'
# samples drive every lap), Adam on both networks with the critic alone for the first 3000 steps, and
# potential-based shaping of the tile reward for the learners. Actor 3e-6 lifts the LrcSSM seed-0 clone by
# +153 (median, mode); the other clones stay within ±100. The starting point of the sweeps.
env: {tile_shaping: true}
finetune: {sigma_max: 0.1, adam: true, actor_lr: 3.0e-6, critic_lr: 1.0e-4, delay_steps: 3000}
