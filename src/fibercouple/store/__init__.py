"""Run folders and their crash-safe step log."""
