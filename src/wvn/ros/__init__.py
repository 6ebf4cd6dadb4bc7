"""ros box of the wvn block diagram."""
