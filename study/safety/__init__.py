"""The safety layer between sensor, controller and pump: sensor guard, meal-bolus guard, rate limits
and low-glucose suspend."""
