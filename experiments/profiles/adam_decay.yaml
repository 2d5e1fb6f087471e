# The best RTRRL recipe of our CarRacing study so far (3 seeds, 10 laps; numbers in the README): Adam on both
# networks, the fresh critic learns alone for the first 2000 steps, then the actor lr decays linearly from 1e-5
# to 1e-6 over 8000 steps; CT-RNN's RFLO gets the readout's Wᵀ as feedback. CT-RNN's median evaluation return
# improves with it; LRU and LrcSSM improve on one seed of three.
finetune: {adam: true, actor_lr: 1.0e-5, critic_lr: 1.0e-3, delay_steps: 2000, decay: linear, decay_steps: 8000,
           feedback: readout}
