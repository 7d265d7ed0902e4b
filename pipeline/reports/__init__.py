"""Markdown writers that render committed metrics into documents (no computation of their own)."""
