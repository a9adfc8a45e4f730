"""The experiment grid behind ``python -m launch.run_experiment``: ``grid`` (the entries), ``state`` (what a
run folder holds), ``runner`` (running them through run_swarm), ``summary`` (evaluation, tables, plot)."""
