# A relaunch reuses a FINISHED run of the same config whatever code or data trained it: for a change
# known not to matter (a comment, a report-only fix). The console still says what differs.
mode: config
