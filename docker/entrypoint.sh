#!/bin/sh
# The image's entrypoint: secrets arrive as files (compose secrets under /run/secrets), named
# by *_FILE variables, the convention of the official images; then the command runs.
#
#   EXOTUTOR_SECRET_KEY_FILE         -> EXOTUTOR_SECRET_KEY (signs the login tokens)
#   EXOTUTOR_DATABASE_PASSWORD_FILE  -> PGPASSWORD (libpq's password for the URL's user, so
#                                       EXOTUTOR_DATABASE_URL carries no password)
set -eu

read_secret() {
    # $1: the variable naming the file, $2: the variable to set from its first line
    file=$(printenv "$1" || true)
    [ -n "$file" ] || return 0
    if [ ! -r "$file" ]; then
        echo "exotutor-entrypoint: $1 = $file: no such readable file" >&2
        exit 2
    fi
    value=$(head -n 1 "$file" | tr -d '\r\n')
    export "$2=$value"
}

read_secret EXOTUTOR_SECRET_KEY_FILE EXOTUTOR_SECRET_KEY
read_secret EXOTUTOR_DATABASE_PASSWORD_FILE PGPASSWORD
unset EXOTUTOR_SECRET_KEY_FILE EXOTUTOR_DATABASE_PASSWORD_FILE

exec "$@"
