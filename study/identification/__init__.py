"""Identification of the controller model (the Lunze structure, paper eq. 9) per virtual patient."""
