"""Policies behind one contract (``reset()`` + ``act(obs) -> Decision``): the LSTM planner, the expert, the PDDL
replanner, and checkpoint loading. Batched forms for the grid's fast path follow `BatchPolicy`."""
