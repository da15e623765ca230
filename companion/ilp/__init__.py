"""Integer linear programmes for coverage and target tracking (thesis Chapter 3)."""
