"""Off-screen renders, plots and the self-contained HTML report."""
