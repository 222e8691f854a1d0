"""Reading and writing LeRobot datasets (v2.0, v2.1, v3.0) with pyarrow and PyAV."""
