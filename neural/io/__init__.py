"""Models on disk and in memory: reachbench's own files (checkpoints, ``model.pt`` +
``config.json``), DeepReach's (:mod:`neural.io.deepreach`), model cards
(:mod:`neural.io.card`), and the model source a run resolves its ``--checkpoint`` into once."""
