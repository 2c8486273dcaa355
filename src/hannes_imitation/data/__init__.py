"""The data layer: dataset stores (training format), raw recordings, merge with time alignment."""
