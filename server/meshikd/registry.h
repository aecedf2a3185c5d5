/*
 * registry.h - models and sessions by id (registry.c), and the one place
 * that turns stored records into live objects: load -> restore ->
 * register. Calls util, store, model and session.
 */
#ifndef MESHIKD_REGISTRY_H
#define MESHIKD_REGISTRY_H

#include "session.h"

int mkd_registry_init(mkd_daemon *d);
void mkd_registry_destroy(mkd_daemon *d);
/* Registers every stored model and session (lazily rebuilt on first use). */
void mkd_registry_scan(mkd_daemon *d);
/* Loads model records not yet registered (another replica's uploads). */
void mkd_registry_scan_models(mkd_daemon *d);
mkd_model *mkd_registry_find_model(mkd_daemon *d, const char *id); /* retained */
/* Registers m (the registry retains it). 0, or -1 at the cap / a taken id. */
int mkd_registry_insert_model(mkd_daemon *d, mkd_model *m);
/* Removes the model (and its stored files) and closes its sessions. 0, or -1 if unknown. */
int mkd_registry_delete_model(mkd_daemon *d, const char *id);
/* Snapshot of the models (each retained); free with mkd_registry_models_free. */
mkd_model **mkd_registry_models(mkd_daemon *d, size_t *count);
void mkd_registry_models_free(mkd_model **list, size_t count);
/* Sessions. */
int mkd_registry_add_session(mkd_daemon *d, mkd_session *s); /* 0, or -1 at the cap */
/* The session (retained), loaded from the store when not held here or
 * when another replica wrote it since; NULL if unknown. */
mkd_session *mkd_registry_find_session(mkd_daemon *d, const char *id);
int mkd_registry_delete_session(mkd_daemon *d, const char *id);
size_t mkd_registry_session_count(mkd_daemon *d);
size_t mkd_registry_model_count(mkd_daemon *d);
/* Every session, retained (free each with mkd_session_release, then the list). */
mkd_session **mkd_registry_sessions(mkd_daemon *d, size_t *count);

#endif /* MESHIKD_REGISTRY_H */
