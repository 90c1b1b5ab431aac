"""Closed-loop rollouts, the evaluation protocol, and the paper-style report."""
