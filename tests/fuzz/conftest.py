"""tests/fuzz holds the long campaign (run by hand) and its mutation module: nothing to collect."""

collect_ignore = ["campaign.py", "mutate.py"]
