"""SSP sources of the paper's scenarios (SSD and SSV files), shipped as package data."""
