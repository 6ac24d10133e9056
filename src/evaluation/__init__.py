"""Closed-loop evaluation: one rollout loop for every env, one summary format, reports, and the evaluate.py run."""
