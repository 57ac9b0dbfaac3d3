"""The controller: the Lunze model, the UKF and disturbance estimator, training data, the GP, the
CFTOC and its QP backends (cvxpy and the native fast path), and the controllers built from them.
Knows nothing of the plant: it sees ticks (time, screened CGM, announcements) and returns commands."""
