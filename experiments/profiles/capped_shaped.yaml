# The base of the sweeps (docs/notebook.md, "A behaviour policy the clones survive", 2026-12-15): the behaviour
# policy's sigma capped at 0.1 (the clones' samples drive every lap), Adam on both networks with the critic alone
# for the first 3000 steps, and potential-based shaping of the tile reward for the learners.
env: {tile_shaping: true}
finetune: {sigma_max: 0.1, adam: true, actor_lr: 3.0e-6, critic_lr: 1.0e-4, delay_steps: 3000}
