"""Evaluation: resumable parallel rollouts, metrics files and reports."""
