# Profile paper: the paper profile (as it is), written by experiments/profile.py.
# Change a value here or select another profile: python experiments/profile.py --help
cells: [ctrnn, lru, lrcssm]
seeds: [0, 1, 2, 3, 4]
demos:            # 3 laps x 1000 frames of the scripted average-human driver
  episodes: 3
  frames: 1000
  driver_seed: 0
model:
  hidden: 64
  latent: 32
  ctrnn_rule: rflo  # the CT-RNN's online gradient: rflo (approximate, the paper's) or rtrl (exact, O(H^2 Z))
pretrain:
  epochs: 20
  lr: 0.001
  seq_len: 32
  batch_size: 2
  rec_weight: 1.0
  val_fraction: 0.1
  shift: 4          # augmentation: each training window of frames moves by up to +-4 pixels
  carry_state: true # windows start from the state the actor reaches along its recording (else from zero)
  keep_best: true   # keep the best scored epoch instead of the last ...
  select_by: driving # ... by the mode policy's return on selection tracks 30001-30002 (or val_loss)
  select_from: 4    # (LineTracking: 2 laps on the squircle layout), scored from epoch 4, every 2 epochs
  select_every: 2
  censor: [brake]   # action dimensions whose rest at the lower bound is fitted as the event u <= 0 (censored), not the point u = 0
env:
  penalty_k: 0.1
  penalty_mode: hull   # the learners' p_t: hull (ours: the hull's distance from the nearest keypoint), wheels (mean wheel distance) or log (log(1 + hull's)); evaluations: hull
  penalty_double_count: false  # the learners' penalty counted twice, as the authors' code does (k_eff ~ 2k); evaluations: once
  lap_steps: 1000
  eval_tracks: [10001, 10002, 10003]
  finetune_track: 20000
  track_per_seed: false  # true: seed s fine-tunes on track finetune_track + 1000*s (a recipe judged on several tracks)
  renderer: fast     # CarRacing: fast (rtrrl.envs.fast_carracing, byte-identical frames, ~3x faster steps) or stock (gymnasium)
  tile_shaping: false  # CarRacing learners (RTRRL, PPO) add potential-based shaping of the tile reward; returns stay the env's
  eval_every_lap: true # fine-tuning evaluates the mode on eval_tracks after every lap: the paper's per-lap line plot
finetune:         # the paper's RTRRL table
  laps: 10
  gamma: 0.99
  lam: 0.95
  actor_lr: 1.0e-06
  critic_lr: 1.0e-05
  warmup_steps: 0
  delay_steps: 0      # actor lr 0 for the first N steps (the critic learns first)
  decay: constant
  decay_steps: 10000
  entropy: 0.0
  anchor: 0.0         # beta_pi: -beta_pi grad KL(pi_theta || pi_clone) per step, the clone run on the same frames; 0: off
  penalty: 1.0e-05
  adam: false         # both networks: Adam's normalisation of the ascent direction (true) or plain SGD
  sigma_max: null     # sigma cap of the behaviour policy while fine-tuning (RTRRL and PPO); null: the model's
  noise_correlation: 0.0  # rho of RTRRL's AR(1) exploration noise within an episode (0: white, the paper's)
  score: textbook     # RTRRL's actor gradient: textbook (the score of the sample taken) or reparam (the authors' code's)
  encoder: frozen     # RTRRL fine-tunes the CNN encoder too (tuned; its gradient truncated to the current step) or not
ppo:              # the PPO baseline on the same checkpoints, laps and evaluation; gamma, lam (GAE), learning
  clip: 0.2       # rates, entropy and penalty are finetune's ("the same hyperparameters")
  epochs: 4       # passes over each lap's rollout
  chunk: 32       # truncated-BPTT length
  minibatch: 8    # chunks per gradient step
  max_grad_norm: 0.5
shift:            # steering offset delta_s after N_s total steps
  delta: 0.2
  after_steps: 10000
  laps: 20
linetracking:     # the real-world experiment, simulated (model, pretrain and finetune settings shared but adam)
  cells: [ctrnn, lru, lrcssm]  # cloned and evaluated
  finetune_cells: [ctrnn, lrcssm]  # the paper fine-tunes no LRU here (its LRU clones failed)
  shift_cells: [ctrnn]  # the paper's shift table is the CT-RNN's
  sessions: 4     # scripted non-expert sessions in MMDVS-LF layout (styles and layouts cycled)
  frames: 3000
  styles: [cautious, late, steady, wobbly]
  demo_layouts: [bean, oval, squircle]
  layout: oval    # evaluation and fine-tuning line
  d_max: 0.35
  max_lap_steps: 4000
  eval_laps: 3
  laps: 10
  event_frame_every: 10
  shift_rad: 0.1           # 0.1 rad = 19 % of the steering range
  shift_after_steps: 3500  # in the third lap, as the paper's 100 s were on its line (ours takes 14 s)
  shift_laps: 10
  adam: true      # RTRRL's optimiser here, at finetune's rates: plain SGD overflows the LrcSSM critics
