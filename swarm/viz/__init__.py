"""Figures of cells and fleets (matplotlib, Agg backend; files only)."""
