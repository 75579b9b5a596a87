#!/usr/bin/env python3
"""An alert command for fibercouple that posts the event to a chat webhook (Mattermost, Slack, Rocket.Chat, Teams'
incoming webhooks all take {"text": ...}).

    fibercouple hold --aligner quadratic --config my-table.toml --alert "python3 examples/alerts/webhook.py URL"

The URL may also come from FIBERCOUPLE_WEBHOOK_URL. fibercouple writes the event as JSON on stdin; this script needs
nothing but the standard library.
"""

import json
import os
import sys
import urllib.request

url = sys.argv[1] if len(sys.argv) > 1 else os.environ.get("FIBERCOUPLE_WEBHOOK_URL", "")
if not url:
    sys.exit("give the webhook's URL as the first argument or in FIBERCOUPLE_WEBHOOK_URL")
event = json.load(sys.stdin)
text = f"**fibercouple: {event['kind']}** ({event['source']}, {event['time']})\n{event['message']}"
request = urllib.request.Request(
    url, data=json.dumps({"text": text}).encode(), headers={"Content-Type": "application/json"}, method="POST"
)
with urllib.request.urlopen(request, timeout=20) as reply:
    if reply.status >= 300:
        sys.exit(f"the webhook answered {reply.status}")
