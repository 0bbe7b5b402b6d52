"""Lateral-velocity estimators behind one interface."""
