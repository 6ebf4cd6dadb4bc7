"""io box of the wvn block diagram."""
