"""learning box of the wvn block diagram."""
