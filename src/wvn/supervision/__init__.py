"""supervision box of the wvn block diagram."""
