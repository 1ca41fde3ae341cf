"""Surgical tasks with scripted experts and injectable failure modes (the scenarios issue)."""
