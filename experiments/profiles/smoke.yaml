# Smoke profile: the whole pipeline on 2 CPU cores in minutes (overrides on top of the paper profile).
seeds: [0]
demos: {episodes: 2, frames: 96}
model: {hidden: 8, latent: 8}
pretrain: {epochs: 2, seq_len: 16, keep_best: false}
env: {lap_steps: 40, eval_tracks: [10001]}
finetune: {laps: 2, actor_lr: 1.0e-4, critic_lr: 1.0e-3, adam: true}
shift: {after_steps: 40, laps: 2}
linetracking: {cells: [lrcssm], finetune_cells: [lrcssm], shift_cells: [lrcssm], sessions: 2, frames: 200,
               max_lap_steps: 100, eval_laps: 2, laps: 2, shift_after_steps: 100, shift_laps: 2}
