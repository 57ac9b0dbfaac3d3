"""The devices between patient and controller: the CGM (with its noise model) and the pump."""
