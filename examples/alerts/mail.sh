#!/bin/sh
# An alert command for fibercouple (--alert examples/alerts/mail.sh): mails the event through the computer's own
# mail system (the `mail` of bsd-mailx or mailutils, relaying through the lab's SMTP server as the system is set up).
# The recipient is FIBERCOUPLE_ALERT_TO (default: the user running the table); the body is the sentence and the
# event as JSON, which fibercouple writes on stdin.
to="${FIBERCOUPLE_ALERT_TO:-$(id -un)}"
subject="fibercouple: ${FIBERCOUPLE_ALERT_KIND} (${FIBERCOUPLE_ALERT_SOURCE})"
{ printf '%s\n\n' "${FIBERCOUPLE_ALERT_MESSAGE}"; cat; } | mail -s "${subject}" "${to}"
