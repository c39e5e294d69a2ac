"""The learning algorithms: one module per family, each with its training loop.

``dqn`` (``train_dqn``), ``rig`` (``train_rig``), ``dreamer`` (``train_dreamer``: DreamerV3
and Dreamer + AIL), ``tabular`` (``train_qlearn``: Q-learning on visual states) and ``bc``
(``train_bc``), plus ``statespace`` (the tabular family's action-based states). A loop uses
the run plumbing of :mod:`reverie.pipeline` and the data of :mod:`reverie.data`, and never
imports another loop. The ``reverie`` command reaches them through ``cli.FAMILIES``.
"""
