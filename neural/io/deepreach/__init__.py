"""DeepReach's files: run folders and their options, its dynamics classes as reachbench
systems, its state dicts as value models, and the options pickle read without running it."""
