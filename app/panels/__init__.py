"""Panels of the main window; each observes the StudyState."""
