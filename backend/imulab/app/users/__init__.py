"""Users, browser sessions (cookie + CSRF), lockout; admin management of users and API tokens."""
