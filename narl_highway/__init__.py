"""narl_highway."""
