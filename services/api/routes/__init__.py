"""One router per resource: jobs, blanks, printers, events, health."""
