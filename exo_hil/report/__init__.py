"""Reviewing sessions: reading MCAP logs, tracking RMS, limits audits, figures."""
