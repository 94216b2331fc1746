"""slam-movable."""
