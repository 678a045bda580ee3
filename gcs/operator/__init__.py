"""The operator client: `cagetrack gcs ...` commands and the MAVLink protocols they speak to vehicles."""
