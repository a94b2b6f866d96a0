"""Scoring estimated poses against truth, and the reports that print the scores."""
