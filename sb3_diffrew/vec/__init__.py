"""The vector layer: the env copies seen as the rows an SB3 algorithm reads.

- ``seats.py``: one env copy through M learner seats (rows follow the vehicles), stepped by
  slot; the seat layer's settings (``n_seats``, ``seat_order``, ``decision_interval``,
  ``horizon``);
- ``vec_env.py``: the seat VecEnv, copy 0 in the learner and the others in worker processes;
- ``supersuit.py``: the other vector layer, PettingZoo's SB3 recipe through SuperSuit;
- ``centering.py``: CR's centering over all copies and the return scaling, learner-side wrappers;
- ``stack.py``: the one place a VecEnv stack is built, from what an algorithm's entry says it
  reads;
- ``pipelining.py``: stepping the copies group by group while the learner acts for the other;
- ``episodes.py``: one episode's account (metrics, return, components), the same for both layers.
"""
