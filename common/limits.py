"""Documented upper bounds on the sizes a user may ask for.

Each bounds something that grows memory or set-up time with its value, and is checked before any
work starts (exit status 2, the bound in the message). The values are far above anything the
paper or the shipped defaults use; raise one here if a real study needs more.
"""

from __future__ import annotations

MIN_STEPS = 2
"""Fewest closed-loop samples of an episode (``bench run --steps``, ``--set episode.steps``, an
agent's training episode): a response needs two samples to have a rise, a settling or an error to
integrate, and a tune scores each candidate over its episode's length."""
MAX_STEPS = 100_000
"""Closed-loop samples of one episode (``bench run --steps``): the trajectory arrays and
``trajectories.csv`` grow with it (the paper's longest episode is 1000)."""
MAX_TRAIN_STEPS = 10_000_000
"""Environment steps of one training (``--steps`` of ``train``, ``sweep``, ``reproduce``, ``perf``):
about 8 h of SB3 here; the paper's longest is 200 000."""
MAX_HORIZON = 200
"""MPC prediction horizon in samples (default 40): CasADi's set-up of the condensed problem grows
steeply with it (a linear plant's QP: about 2 s at 200, 20 s at 500, measured here)."""
MAX_NLP_HORIZON = 100
"""MPC horizon for a nonlinear plant, whose shooting NLP is set up in CasADi expressions that grow
much faster (the pendulum: about 1 s at 50, 13 s at 100, 110 s at 150, measured here)."""
MAX_POPULATION = 1024
"""Agents trained together (``bench perf training --population``, seeds of one ``bench train``):
the stacked networks and replay buffers grow with it."""
MAX_ROUNDS = 100
"""Alternating rounds of ``bench perf training``."""
MAX_THREADS = 256
"""Threads of the numerical libraries (``threads``, ``--threads``)."""
MAX_SEED = 2**32 - 1
"""Largest seed: numpy's legacy seeding (used by SB3) takes 32-bit seeds."""
MAX_LIST = 1000
"""Entries of one comma-separated list (seeds, presets, controllers)."""
MAX_VECTOR = 1000
"""Entries of one vector setting (``plant.x0``, ``lqr.Q``, ``place.poles``)."""
MAX_BUFFER = 10_000_000
"""TD3 replay-buffer capacity in transitions (preallocated)."""
MAX_REPLAY = 100_000_000
"""Replay transitions one population group holds in memory (agents x ``buffer_size``, preallocated
as float32 rows of 10 to 30 numbers here: 4 to 12 GB at the bound; the default, 64 agents x 100 000,
is 6.4 million)."""
MAX_WIDTH = 4096
"""Width of one hidden layer of the TD3 networks."""
MAX_BATCH = 65_536
"""TD3 minibatch size."""
MAX_TEXT = 1000
"""Characters of one text value (a name or a path given with ``--set``)."""
MAX_LAYERS = 16
"""Hidden layers of the TD3 networks (``hidden``): each adds parameters and time to every step."""
MAX_GRADIENT_STEPS = 1000
"""TD3 gradient steps per environment step (``gradient_steps``): training time grows with it."""
MAX_EPISODES = 10_000
"""Episodes per controller of one ``bench robust`` (``--episodes`` times the values of a grid): each
keeps its trajectory in memory until it is written and in ``trajectories.csv.gz`` (10 000 episodes x
5 controllers x 400 steps is 2e7 rows, about 3 GB as a table)."""
MAX_DISTURBANCE = 1e6
"""Largest magnitude of a scenario's noise std (``[noise]``, ``[process]``) and load size (``[load]``), in
their units or as a fraction: far beyond any physical loop, and small enough that the draws and the
closed loop stay inside float64 (a std of 1e308 overflows the draw itself; 1e9 still runs cleanly on
every plant here, measured)."""
MAX_GRID = 100
"""Values of one robustness grid (``--vary plant.<p>=lo:hi:n``): every value runs every episode again."""
