# DreamerV3-style world model with actor-critic in imagination; rewards from the env or from AIL.
defaults:
  - dreamer_schema
  - _self_

name: dreamer  # learner family
reward: ail  # ail: a discriminator rewards imagined states (env reward never used); env: DreamerV3
task: wood  # circle, wood or survival: the expert that records the demonstrations, and the metrics
size: cpu  # world model size: tiny, cpu, small or medium (reverie.modules.world_model)
kernel: 4  # conv kernel of the encoder and decoder (4, or odd: 5 as torchrl's blocks need)
demos: null  # a demonstrations folder (reverie demos, or crafter .npz episodes); null: record them
demo_episodes: 16  # expert episodes to record when demos is null
demo_length: 500  # step cap of a recorded episode
expert_first_step: true  # mark expert episodes' first steps as starts in the RSSM, as Dreamer's own
ail_reward: airl  # airl: ln D - ln(1-D); gail: -ln(1-D); logd: ln D
disc_action: false  # the discriminator also sees the action
disc_head: concat  # with disc_action: concat (one MLP on [s, a]) or per_action (a logit per action from s)
disc_normalize: false  # standardise the discriminator's state inputs by running statistics (the penalty in those units)
disc_hidden: 256  # discriminator width
disc_layers: 2  # discriminator hidden layers
gradient_penalty: 10.0  # lambda of the discriminator's gradient penalty
spectral_norm: false  # spectral normalisation of the discriminator's layers
disc_optim: {name: adam, lr: 0.0001, eps: 1.0e-08, betas: [0.9, 0.99], weight_decay: 0.0, grad_clip: 100.0}  # the discriminator's optimiser
disc_negatives: both  # the discriminator's policy samples: imagined (prior) states, replay (posterior) states, or both
disc_action_negatives: 0.0  # share of the negatives that are expert states paired with another action (disc_action only): D must judge the move
expert_share: 0.25  # share of each world-model batch drawn from the expert's chunks (AIL only; 0: agent replay only)
reward_share: 0.0  # share of the replay chunks drawn around a row with a nonzero reward (reward env only; 0: uniform, as DreamerV3)
batch_size: 16  # sequences per update
batch_length: 64  # steps per sequence
updates_per_batch: 1  # updates after each collector batch (with collector.frames_per_batch: the replay ratio)
init_random_frames: 5000  # uniformly random frames before the first update
horizon: 15  # imagination horizon
imagine_starts: null  # posterior states imagination starts from, drawn at random; null: all of the batch's, as DreamerV3
gamma: 0.997  # discount
lmbda: 0.95  # lambda of the returns
entropy: 0.0003  # actor entropy bonus
free_bits: 1.0  # nats of KL left unpenalised
beta_pred: 1.0  # weight of the pixel, reward and continue losses
beta_dyn: 0.5  # weight of the dynamics KL
beta_rep: 0.1  # weight of the representation KL
# optimisers: Adam's second moment decays at 0.99 (DreamerV3: 0.999, a memory longer than the early updates of a CPU run)
model_optim: {name: adam, lr: 0.0001, eps: 1.0e-08, betas: [0.9, 0.99], weight_decay: 0.0, grad_clip: 1000.0}  # the world model's (its clip covers the heads too)
head_lr: 0.001  # learning rate of the reward and continue heads within model_optim (fitting more than the mean within a CPU run's updates)
standardize_heads: true  # heads, actor and critic read the model state standardised by running estimates (false: raw, as DreamerV3)
actor_optim: {name: adam, lr: 0.0001, eps: 1.0e-08, betas: [0.9, 0.99], weight_decay: 0.0, grad_clip: 100.0}  # the actor's
critic_optim: {name: adam, lr: 0.001, eps: 1.0e-08, betas: [0.9, 0.99], weight_decay: 0.0, grad_clip: 100.0}  # the critic's (a two-hot head, as the reward head, at 1e-3)
eval_exploration: random  # evaluation episodes: random samples the policy (as DreamerV3), deterministic takes its mode
eval_greedy: true  # also evaluate the mode, logged beside under names ending in _greedy
