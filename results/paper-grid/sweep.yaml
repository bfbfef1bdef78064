name: paper-grid
algos:
- madqn
- mappo
- qmix
rewards:
- cr
- dr
- gr
penetrations:
- 0.25
- 0.5
- 0.75
- 1.0
seeds:
- 0
- 1
- 2
episodes: 3000
sets: []
eval_trials: 3
eval_episodes: 100
n_envs: 1
profile: paper
