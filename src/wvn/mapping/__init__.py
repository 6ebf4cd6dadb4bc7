"""mapping box of the wvn block diagram."""
