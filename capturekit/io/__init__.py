"""One module per file format: scenario TOML, Parquet, rosbag2, manifests."""
