"""One script per paper table or figure; each is a pure function of result files."""
