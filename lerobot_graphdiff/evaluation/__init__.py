"""Offline evaluation of trained policies on held-out episodes."""
