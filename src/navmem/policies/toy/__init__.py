"""The toy action policy: a small CNN over frames plus a bag of instruction words (`modeling`)."""
