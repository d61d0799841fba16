//! Evaluation metrics: Eigen depth metrics and the Temporal Consistency Metric.
