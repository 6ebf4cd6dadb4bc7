"""features box of the wvn block diagram."""
