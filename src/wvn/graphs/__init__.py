"""graphs box of the wvn block diagram."""
