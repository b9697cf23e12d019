"""Figures of cells and fleets (matplotlib, Agg backend; files only): ``cells``."""

__all__ = ["cells"]
