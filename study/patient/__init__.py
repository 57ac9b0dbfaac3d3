"""The virtual patient: the 30 UVA/Padova parameter sets, the Dalla Man plant with its diurnal
insulin sensitivity, and quantities measured on the plant (insulin gain, drop per unit)."""
