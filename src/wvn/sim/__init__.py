"""sim box of the wvn block diagram."""
