"""planning box of the wvn block diagram."""
