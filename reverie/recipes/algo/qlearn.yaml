# Tabular Q-learning on visual states with action primitives and Boltzmann exploration.
defaults:
  - qlearn_schema
  - _self_

name: qlearn  # learner family
gamma: 0.8  # discount of the shooting task (the paper's gamma_g)
alpha: 0.02  # learning rate of the tabular update (small: the targets are noisy, replay speeds it)
temperature_init: 0.2  # Boltzmann temperature at the start; values lie in [0, 3], gaps ~0.1
temperature_end: 0.02  # Boltzmann temperature after annealing (near greedy)
temperature_frames: null  # actions over which the temperature falls geometrically; null: the stage's
temperature_relative: false  # true: the temperature is a share of each state's value spread (max - min)
max_repeats: 30  # cap on the primitives of one action (an action lasts until the state changes)
design: grid  # ball-goal bins (tabular.DESIGNS): grid (the paper's), wide or wide_near
states: grid  # grid: the hand-designed states; actions: grid cells merged by greedy action
construct_frames: 7500  # states=actions: actions learned on the grid before merging
lem: false  # Learning from Easy Missions: start near the goal, move away as success comes
lem_start: 0.0  # the first mission level (0 easiest)
lem_step: 0.1  # mission increase per stage (0.25 is a jump the learner stalls at)
lem_end: 1.0  # the last mission level (1: arbitrary starts); the keeper speeds follow at it
lem_keeper_speeds: [1.0]  # keeper speeds scheduled after the missions (e.g. [0.0, 0.5, 1.0])
lem_window: 20  # episodes over which the success rate is measured
lem_threshold: 0.3  # success rate that opens the next stage
coordination: none  # none, or how Q_g and Q_k combine against a keeper: sum, switch, learn
goal_run: null  # a run folder with a learned shooting table; null: learn it first
keeper_run: null  # a run folder with a learned avoiding table; null: learn it first
goal_frames: 15000  # actions to learn Q_g when goal_run is null
keeper_frames: 3000  # actions to learn Q_k when keeper_run is null
keeper_gamma: 0.1  # discount of the avoiding task (the paper's gamma_r)
new_state_temperature: 10.0  # coordination=learn: temperature multiplier on new sub-states
collision_penalty: 1.0  # coordination=learn: reward subtracted per collision
switch_rule: keeper_large  # coordination=switch: keeper_large, or keeper_large_alone
replay_size: 100000  # transitions kept for replay per stage; 0: online updates only (the paper)
replay_batch: 64  # transitions per replayed batch
replay_updates: 8  # replayed batches per collected batch (about 50 replays per transition)
n_steps: 8  # steps per update target (n-step returns); 1: the paper's one-step update
demo_trials: 0  # trials of the true-state controller kept in a replay of their own per shooting stage (0: none)
demo_updates: 8  # demonstration batches replayed per collected batch, when demo_trials > 0
handover_share: 0.0  # shooting stages: share of training trials the true-state controller finishes after a random roll-in (AggreVaTe); 0: none
handover_actions: 60  # the most learner actions before such a handover
expert_weight: 0.0  # weight of DQfD's large-margin term on rows with an expert's action (the demonstrations'; with expert_labels, the learner's own); 0: none
expert_margin: 0.1  # the lead over every other action that term asks of the expert's
expert_labels: false  # shooting stages: label each of the learner's own actions with the true-state controller's choice there (DAgger's labels; needs expert_weight > 0)
dagger_trials: 0  # shooting stages: greedy trials from arbitrary starts, labelled by the true-state controller, every dagger_every actions (DAgger's rounds; needs expert_weight > 0); 0: none
dagger_every: 5000  # actions between those rounds
failure_penalty: 0.0  # shooting stages: subtracted from the reward when a trial ends without a goal (off the field; not the time limit)
state_transforms: []  # coordination=none, states=grid: Hydra nodes ({_target_: ...}) of torchrl transforms on whole actions, appended after the primitives; one that resizes discrete_state resizes the table
timeout_penalty: 0.0  # shooting stages: subtracted from the reward where the time limit ends a trial (it still bootstraps)
action_cost: 0.0  # shooting stages: subtracted from the reward of every action (a cycle loses value with each turn)
eval_exploration: deterministic  # evaluation trials: deterministic is greedy (the paper's); random samples the Boltzmann policy at the schedule's final temperature
eval_greedy: true  # with eval_exploration=random, also play greedily, logged under names ending in _greedy
