"""Summaries of a run folder: CSV of every episode, Markdown tables (:mod:`.tables`) and plots (:mod:`.plotting`)."""
