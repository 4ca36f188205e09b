"""Closed-loop evaluation: rollouts of a policy in the sim, success statistics, reports."""
