"""The experimenter dashboard's API (`/api/admin`) and page (`/admin`).

`admin_router` is what the app factory includes; see `views` for the routes and `auth` for
the security decisions (argon2, server-side sessions, CSRF, rate limits, deny by default).
"""

from lfd_study.api.admin.views import admin_router

__all__ = ["admin_router"]
