"""eval box of the wvn block diagram."""
