"""DAgger training (paper Algorithm 1): configuration, on-disk aggregated data set, trainer."""
