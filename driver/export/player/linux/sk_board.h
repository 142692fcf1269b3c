// The Linux build's "board": the pins are the shim's, the log goes to stderr.
#pragma once
#define SK_GO_PIN 2
#define SK_STOP_PIN 3
#define SK_LOG(line) shim_log(line)
// A pty and a simulator on a shared host answer later than a servo on a wire.
#define SK_REPLY_SLACK_US 20000
