"""Cross-Entropy Policy Search (ask/tell) and the distributed episode orchestration."""
