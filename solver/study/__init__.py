"""The validation study: agreement statistics, sensitivity analysis, w sweep, study files."""
