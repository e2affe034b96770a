/* CableTow.so: the FMU's own FMI 2.0 binary, a thin loader in front of pythonfmu's binary.
 *
 * Compiled by fmu/build.py at build time (gcc -shared -fPIC, Python headers only for the types; the
 * Python functions are looked up with dlsym, so the .so links nothing but libdl):
 *
 *   CT_LIBPYTHON     the libpython3.x.so of the Python that built the FMU (has numpy and scipy)
 *   CT_PYTHONHOME    its sys.base_prefix
 *   CT_SEARCH_PATH   ':'-separated sys.path for an interpreter this binary starts (stdlib, lib-dynload,
 *                    the build environment's site-packages); written at build time
 *   CT_PY_VERSION    "3.11": a host that already runs another Python is refused with a message
 *   CT_INNER         file name of pythonfmu's original binary, next to this one
 *   CT_INPUT_DERIVATIVES  "{input vr, derivative vr}, ..." pairs: the slave's local that holds each
 *                    input's first derivative (empty: fmi2SetRealInputDerivatives goes to pythonfmu)
 *
 * What it does that pythonfmu's binary alone does not:
 *   - loads libpython itself (dlopen RTLD_GLOBAL) when the host has none, and starts the interpreter
 *     isolated from the environment (no PYTHONHOME/PYTHONPATH/LD_PRELOAD needed, no signal handlers,
 *     no site .pth hooks), only if the host has not started one; it never finalises it, so the host
 *     can return from main (pythonfmu only finalises an interpreter it started itself);
 *   - decodes the resource URI completely (pythonfmu decodes "%20" only: "ø", "#", "%" crashed);
 *   - forwards log messages with every '%' doubled (pythonfmu hands them to the host's printf-style
 *     logger as the format), so a '%' in a path or message cannot crash the host;
 *     messages of status warning and above always reach the host, the others when logging is on;
 *   - returns fmi2Error (not OK) from a call during which the slave logged an error: the slave reports
 *     refused parameters that way instead of raising (which pythonfmu turns into fmi2Fatal);
 *   - fmi2GetBooleanStatus(fmi2Terminated) is false: a Discard never asks the master to stop;
 *   - implements fmi2SetRealInputDerivatives (pythonfmu answers "not supported") for first derivatives:
 *     each is an fmi2SetReal of the input's derivative local (CT_INPUT_DERIVATIVES), all checked first;
 *   - compensates three reference-count faults of pythonfmu 0.7.0's fmi2Instantiate: it releases the
 *     slave module's __dict__ once per call (a borrowed reference), it inserts the resources folder
 *     into sys.path once more per call with a leaked reference, and it leaks the list it makes of the
 *     slave class's __mro__ (a few str/bytes of the class names, not tracked by gc, stay leaked).
 * Everything else is forwarded unchanged to pythonfmu's binary.
 */
#define _GNU_SOURCE
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <dlfcn.h>
#include <errno.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#ifndef CT_LIBPYTHON
#error "CT_LIBPYTHON must be defined at build time"
#endif
#ifndef CT_INNER
#define CT_INNER "cabletow_pythonfmu.so"
#endif
#ifndef CT_CLASS
#define CT_CLASS "CableTow"          /* the slave class (pythonfmu's model identifier) */
#endif
#ifndef CT_INPUT_DERIVATIVES
#define CT_INPUT_DERIVATIVES
#endif

#define EXPORT __attribute__((visibility("default")))

/* ---- FMI 2.0 types (fmi2TypesPlatform.h / fmi2FunctionTypes.h) -------------------------------- */
typedef void *fmi2Component;
typedef void *fmi2ComponentEnvironment;
typedef void *fmi2FMUstate;
typedef unsigned int fmi2ValueReference;
typedef double fmi2Real;
typedef int fmi2Integer;
typedef int fmi2Boolean;
typedef char fmi2Char;
typedef const fmi2Char *fmi2String;
typedef char fmi2Byte;
typedef enum { fmi2OK, fmi2Warning, fmi2Discard, fmi2Error, fmi2Fatal, fmi2Pending } fmi2Status;
typedef enum { fmi2ModelExchange, fmi2CoSimulation } fmi2Type;
typedef enum { fmi2DoStepStatus, fmi2PendingStatus, fmi2LastSuccessfulTime, fmi2Terminated } fmi2StatusKind;
typedef void (*fmi2CallbackLogger)(fmi2ComponentEnvironment, fmi2String, fmi2Status, fmi2String, fmi2String, ...);
typedef struct {
    fmi2CallbackLogger logger;
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(fmi2ComponentEnvironment, fmi2Status);
    fmi2ComponentEnvironment componentEnvironment;
} fmi2CallbackFunctions;
#define fmi2True 1
#define fmi2False 0

/* ---- the per-instance wrapper --------------------------------------------------------------- */
typedef struct {
    void *inner;                       /* pythonfmu's component */
    fmi2CallbackFunctions host;        /* the host's callbacks */
    fmi2CallbackFunctions mine;        /* what pythonfmu gets: our logger, env = this struct */
    int logging_on;
    char **categories;                 /* fmi2SetDebugLogging's list (NULL: all categories) */
    size_t n_categories;
    fmi2Status worst;                  /* worst status the slave logged during the current call */
    char *name;
} Shim;

/* ---- the Python C API, looked up at run time ------------------------------------------------ */
static struct {
    int (*IsInitialized)(void);
    const char *(*GetVersion)(void);
    PyStatus (*PreInitialize)(const PyPreConfig *);
    void (*PreConfig_InitIsolatedConfig)(PyPreConfig *);
    void (*Config_InitIsolatedConfig)(PyConfig *);
    PyStatus (*Config_SetBytesString)(PyConfig *, wchar_t **, const char *);
    PyStatus (*WideStringList_Append)(PyWideStringList *, const wchar_t *);
    PyStatus (*InitializeFromConfig)(const PyConfig *);
    void (*Config_Clear)(PyConfig *);
    int (*Status_Exception)(PyStatus);
    wchar_t *(*DecodeLocale)(const char *, size_t *);
    void (*RawFree)(void *);
    PyThreadState *(*SaveThread)(void);
    PyGILState_STATE (*GILEnsure)(void);
    void (*GILRelease)(PyGILState_STATE);
    PyObject *(*ImportModule)(const char *);
    PyObject *(*ModuleGetDict)(PyObject *);
    void (*IncRef)(PyObject *);
    void (*DecRef)(PyObject *);
    PyObject *(*SysGetObject)(const char *);
    Py_ssize_t (*ListSize)(PyObject *);
    PyObject *(*ListGetItem)(PyObject *, Py_ssize_t);
    int (*ListInsert)(PyObject *, Py_ssize_t, PyObject *);
    int (*SequenceDelItem)(PyObject *, Py_ssize_t);
    PyObject *(*UnicodeFromString)(const char *);
    const char *(*UnicodeAsUTF8)(PyObject *);
    int (*ObjectRichCompareBool)(PyObject *, PyObject *, int);
    PyObject *(*ObjectStr)(PyObject *);
    void (*ErrFetch)(PyObject **, PyObject **, PyObject **);
    void (*ErrClear)(void);
    PyObject *(*GetAttrString)(PyObject *, const char *);
    PyObject *(*SequenceList)(PyObject *);
    PyObject *(*CallMethod)(PyObject *, const char *, const char *, ...);
    PyTypeObject *ListType;
} py;

static pthread_mutex_t load_lock = PTHREAD_MUTEX_INITIALIZER;
static void *inner_lib;                /* pythonfmu's binary (never closed) */
static char load_error[1024];
static char own_dir[4096];             /* binaries/linux64 of this FMU */

#define INNER_FUNCTIONS(X) \
    X(fmi2Instantiate) X(fmi2FreeInstance) X(fmi2SetDebugLogging) X(fmi2SetupExperiment) \
    X(fmi2EnterInitializationMode) X(fmi2ExitInitializationMode) X(fmi2Terminate) X(fmi2Reset) \
    X(fmi2GetReal) X(fmi2GetInteger) X(fmi2GetBoolean) X(fmi2GetString) X(fmi2SetReal) X(fmi2SetInteger) \
    X(fmi2SetBoolean) X(fmi2SetString) X(fmi2GetFMUstate) X(fmi2SetFMUstate) X(fmi2FreeFMUstate) \
    X(fmi2SerializedFMUstateSize) X(fmi2SerializeFMUstate) X(fmi2DeSerializeFMUstate) \
    X(fmi2GetDirectionalDerivative) X(fmi2SetRealInputDerivatives) X(fmi2GetRealOutputDerivatives) \
    X(fmi2DoStep) X(fmi2CancelStep) X(fmi2GetStatus) X(fmi2GetRealStatus) X(fmi2GetIntegerStatus) \
    X(fmi2GetBooleanStatus) X(fmi2GetStringStatus)

#define DECLARE_POINTER(f) static void *inner_##f;
INNER_FUNCTIONS(DECLARE_POINTER)

static void set_error(const char *fmt, ...)
{
    va_list args;
    va_start(args, fmt);
    vsnprintf(load_error, sizeof load_error, fmt, args);
    va_end(args);
}

static int lookup_python(void *lib)
{
#define PYSYM(field, name) \
    if (!(*(void **)&py.field = dlsym(lib, name))) { set_error("%s has no symbol %s", CT_LIBPYTHON, name); return -1; }
    PYSYM(IsInitialized, "Py_IsInitialized") PYSYM(GetVersion, "Py_GetVersion")
    PYSYM(PreInitialize, "Py_PreInitialize") PYSYM(PreConfig_InitIsolatedConfig, "PyPreConfig_InitIsolatedConfig")
    PYSYM(Config_InitIsolatedConfig, "PyConfig_InitIsolatedConfig")
    PYSYM(Config_SetBytesString, "PyConfig_SetBytesString") PYSYM(WideStringList_Append, "PyWideStringList_Append")
    PYSYM(InitializeFromConfig, "Py_InitializeFromConfig") PYSYM(Config_Clear, "PyConfig_Clear")
    PYSYM(Status_Exception, "PyStatus_Exception") PYSYM(DecodeLocale, "Py_DecodeLocale")
    PYSYM(RawFree, "PyMem_RawFree") PYSYM(SaveThread, "PyEval_SaveThread")
    PYSYM(GILEnsure, "PyGILState_Ensure") PYSYM(GILRelease, "PyGILState_Release")
    PYSYM(ImportModule, "PyImport_ImportModule") PYSYM(ModuleGetDict, "PyModule_GetDict")
    PYSYM(IncRef, "Py_IncRef") PYSYM(DecRef, "Py_DecRef") PYSYM(SysGetObject, "PySys_GetObject")
    PYSYM(ListSize, "PyList_Size") PYSYM(ListGetItem, "PyList_GetItem") PYSYM(ListInsert, "PyList_Insert")
    PYSYM(SequenceDelItem, "PySequence_DelItem") PYSYM(UnicodeFromString, "PyUnicode_FromString")
    PYSYM(UnicodeAsUTF8, "PyUnicode_AsUTF8") PYSYM(ObjectRichCompareBool, "PyObject_RichCompareBool")
    PYSYM(ObjectStr, "PyObject_Str") PYSYM(ErrFetch, "PyErr_Fetch") PYSYM(ErrClear, "PyErr_Clear")
    PYSYM(GetAttrString, "PyObject_GetAttrString") PYSYM(SequenceList, "PySequence_List")
    PYSYM(CallMethod, "PyObject_CallMethod") PYSYM(ListType, "PyList_Type")
#undef PYSYM
    return 0;
}

/* Start an interpreter isolated from the environment: home and sys.path from the build. */
static int start_python(void)
{
    PyPreConfig pre;
    py.PreConfig_InitIsolatedConfig(&pre);
    pre.utf8_mode = 1;                       /* paths are UTF-8 whatever the host's locale (env -i: C) */
    PyStatus st = py.PreInitialize(&pre);
    if (py.Status_Exception(st)) { set_error("Py_PreInitialize failed: %s", st.err_msg ? st.err_msg : "?"); return -1; }

    PyConfig config;
    py.Config_InitIsolatedConfig(&config);
    config.site_import = 0;                  /* no .pth start-up hooks (the ROS wheels re-execute Python) */
    config.install_signal_handlers = 0;      /* the host's signals stay the host's */
    config.write_bytecode = 0;               /* the FMU's folder may be read-only */
    st = py.Config_SetBytesString(&config, &config.home, CT_PYTHONHOME);
    if (!py.Status_Exception(st)) st = py.Config_SetBytesString(&config, &config.program_name, "CableTow.fmu");
    /* the recorded path list lives whole in .rodata (a char[] initialised from it may be built from
       immediate stores instead, split at any length); strtok_r works on a heap copy */
    static const char search_path[] = CT_SEARCH_PATH;
    char *paths = strdup(search_path);
    if (!paths) { set_error("out of memory copying the search path"); py.Config_Clear(&config); return -1; }
    for (char *save = NULL, *p = strtok_r(paths, ":", &save); p && !py.Status_Exception(st); p = strtok_r(NULL, ":", &save)) {
        wchar_t *w = py.DecodeLocale(p, NULL);
        if (!w) { set_error("cannot decode the path %s", p); free(paths); py.Config_Clear(&config); return -1; }
        st = py.WideStringList_Append(&config.module_search_paths, w);
        py.RawFree(w);
    }
    free(paths);
    config.module_search_paths_set = 1;
    if (!py.Status_Exception(st)) st = py.InitializeFromConfig(&config);
    py.Config_Clear(&config);
    if (py.Status_Exception(st)) {
        set_error("starting Python (%s, home %s) failed: %s", CT_LIBPYTHON, CT_PYTHONHOME, st.err_msg ? st.err_msg : "?");
        return -1;
    }
    py.SaveThread();                         /* release the GIL; never finalised (see the top) */
    return 0;
}

/* Load (once) libpython if the host has none, start Python if nobody has, load pythonfmu's binary. */
static int ensure_loaded(void)
{
    int rc = -1;
    pthread_mutex_lock(&load_lock);
    if (inner_lib) { rc = 0; goto out; }
    Dl_info info;
    if (!dladdr((void *)&ensure_loaded, &info) || !info.dli_fname) { set_error("dladdr failed"); goto out; }
    char *real = realpath(info.dli_fname, NULL);
    snprintf(own_dir, sizeof own_dir, "%s", real ? real : info.dli_fname);
    free(real);
    char *slash = strrchr(own_dir, '/');
    if (slash) *slash = '\0'; else strcpy(own_dir, ".");

    void *lib = RTLD_DEFAULT;
    if (!dlsym(RTLD_DEFAULT, "Py_IsInitialized")) {          /* no Python in the host: bring ours */
        lib = dlopen(CT_LIBPYTHON, RTLD_NOW | RTLD_GLOBAL);
        if (!lib) { set_error("cannot load the Python runtime the FMU was built with: %s", dlerror()); goto out; }
    }
    if (lookup_python(lib) != 0) goto out;
    const char *version = py.GetVersion();
    size_t n = strlen(CT_PY_VERSION);
    if (strncmp(version, CT_PY_VERSION, n) != 0 || (version[n] != '.' && version[n] != ' ')) {
        set_error("the host runs Python %.20s; this FMU needs CPython %s (%s)", version, CT_PY_VERSION, CT_LIBPYTHON);
        goto out;
    }
    if (!py.IsInitialized() && start_python() != 0) goto out;

    char path[4200];
    snprintf(path, sizeof path, "%s/%s", own_dir, CT_INNER);
    void *inner = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!inner) { set_error("cannot load %s: %s", path, dlerror()); goto out; }
#define LOOKUP(f) if (!(inner_##f = dlsym(inner, #f))) { set_error("%s has no %s", path, #f); goto out; }
    INNER_FUNCTIONS(LOOKUP)
#undef LOOKUP
    inner_lib = inner;
    rc = 0;
out:
    pthread_mutex_unlock(&load_lock);
    return rc;
}

/* ---- logging ----------------------------------------------------------------------------------- */
static void clear_categories(Shim *s)
{
    for (size_t i = 0; i < s->n_categories; i++) free(s->categories[i]);
    free(s->categories);
    s->categories = NULL;
    s->n_categories = 0;
}

static const char *category_of(fmi2Status status)
{
    static const char *names[] = {"logAll", "logStatusWarning", "logStatusDiscard", "logStatusError",
                                  "logStatusFatal", "logStatusPending"};
    return status >= 0 && status <= fmi2Pending ? names[status] : "logAll";
}

/* The message as a format with no arguments: every '%' doubled. Hosts that format it (C hosts) print
 * the text; hosts that take it as text (many Python hosts) show '%%' for '%'. Never NULL. */
static char *as_format(const char *text)
{
    size_t n = 0;
    for (const char *p = text; *p; p++) n += *p == '%' ? 2 : 1;
    char *out = malloc(n + 1), *q = out;
    if (!out) return NULL;
    for (const char *p = text; *p; p++) {
        *q++ = *p;
        if (*p == '%') *q++ = '%';
    }
    *q = '\0';
    return out;
}

/* pythonfmu passes each message as the format argument with no arguments: treat it as text. */
static void shim_logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                        fmi2String message, ...)
{
    Shim *s = env;
    if (!s) return;
    if ((status == fmi2Warning || status == fmi2Error) && status > s->worst) s->worst = status;
    const char *cat = category && *category ? category : category_of(status);
    int wanted = status >= fmi2Warning;                  /* warnings and errors always reach the host */
    for (size_t i = 0; !wanted && s->logging_on && i <= s->n_categories; i++)
        wanted = s->n_categories == 0 || (i < s->n_categories && strcmp(s->categories[i], cat) == 0);
    if (s->host.logger && wanted) {
        char *text = as_format(message ? message : "");
        s->host.logger(s->host.componentEnvironment, name ? name : s->name, status, cat,
                       text ? text : "(out of memory)");
        free(text);
    }
}

static void host_log(const fmi2CallbackFunctions *cb, fmi2String name, fmi2Status status, const char *fmt, ...)
{
    char text[2048];
    va_list args;
    va_start(args, fmt);
    vsnprintf(text, sizeof text, fmt, args);
    va_end(args);
    if (cb && cb->logger) {
        char *escaped = as_format(text);
        cb->logger(cb->componentEnvironment, name ? name : "CableTow", status, category_of(status),
                   escaped ? escaped : "(out of memory)");
        free(escaped);
    } else {
        fprintf(stderr, "CableTow: %s\n", text);
    }
}

/* The status to return: the inner status, raised to fmi2Error / fmi2Warning if the slave logged one. */
static fmi2Status merge(Shim *s, fmi2Status status)
{
    if (status < fmi2Error && s->worst == fmi2Error) return fmi2Error;
    if (status == fmi2OK && s->worst == fmi2Warning) return fmi2Warning;
    return status;
}

/* ---- resource URI ----------------------------------------------------------------------------- */
static int hexval(char c)
{
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
}

/* file:///a/b%C3%B8, file://localhost/a/b, file:/a/b or a plain path -> /a/bø (percent-decoded). */
static void uri_to_path(const char *uri, char *out, size_t size)
{
    const char *p = uri;
    if (strncmp(p, "file://localhost/", 17) == 0) p += 16;
    else if (strncmp(p, "file:///", 8) == 0) p += 7;
    else if (strncmp(p, "file:/", 6) == 0) p += 5;
    size_t k = 0;
    for (; *p && k + 1 < size; p++) {
        int hi, lo;
        if (*p == '%' && (hi = hexval(p[1])) >= 0 && (lo = hexval(p[2])) >= 0) {
            out[k++] = (char)(hi * 16 + lo);
            p += 2;
        } else {
            out[k++] = *p;
        }
    }
    out[k] = '\0';
    while (k > 1 && out[k - 1] == '/') out[--k] = '\0';
}

static int is_dir(const char *path)
{
    struct stat st;
    return stat(path, &st) == 0 && S_ISDIR(st.st_mode);
}

static int mro_orphans(const char *module, PyObject **keep, int n_keep, int release);

/* Before pythonfmu's fmi2Instantiate: import the slave module (a clear message if that fails) and hold
 * one extra reference to its __dict__, which pythonfmu releases once per call without owning it.
 * Returns the length of sys.path (or -1 on failure). */
static Py_ssize_t before_instantiate(const fmi2CallbackFunctions *cb, fmi2String name, const char *resources,
                                     char *module, size_t module_size, PyObject **keep, int *n_keep)
{
    char file[4400];
    module[0] = '\0';
    snprintf(file, sizeof file, "%s/slavemodule.txt", resources);
    FILE *fh = fopen(file, "r");
    if (!fh || !fgets(module, (int)module_size, fh)) {
        host_log(cb, name, fmi2Error, "cannot read %s: %s", file, strerror(errno));
        if (fh) fclose(fh);
        return -1;
    }
    fclose(fh);
    module[strcspn(module, "\r\n")] = '\0';
    snprintf(file, sizeof file, "%s/%s.py", resources, module);
    if (access(file, R_OK) != 0) { host_log(cb, name, fmi2Error, "cannot read %s", file); return -1; }

    Py_ssize_t n = -1;
    PyGILState_STATE gil = py.GILEnsure();
    PyObject *path = py.SysGetObject("path");
    PyObject *dir = py.UnicodeFromString(resources);
    int present = 0;
    for (Py_ssize_t i = 0; path && dir && i < py.ListSize(path) && !present; i++)
        present = py.ObjectRichCompareBool(py.ListGetItem(path, i), dir, Py_EQ) == 1;
    if (path && dir && !present) py.ListInsert(path, 0, dir);       /* our own, lasting entry */
    if (dir) py.DecRef(dir);
    PyObject *mod = py.ImportModule(module);
    if (!mod) {
        PyObject *type, *value, *tb;
        py.ErrFetch(&type, &value, &tb);
        PyObject *text = value ? py.ObjectStr(value) : NULL;
        host_log(cb, name, fmi2Error, "importing the slave module %s from %s failed: %s", module, resources,
                 text ? py.UnicodeAsUTF8(text) : "unknown error");
        if (text) py.DecRef(text);
        if (type) py.DecRef(type);
        if (value) py.DecRef(value);
        if (tb) py.DecRef(tb);
        py.ErrClear();
    } else {
        py.IncRef(py.ModuleGetDict(mod));
        py.DecRef(mod);
        n = path ? py.ListSize(path) : 0;
        *n_keep = mro_orphans(module, keep, 0, 0);
    }
    py.GILRelease(gil);
    return n;
}

/* Lists equal to the slave class's __mro__ held by nothing but gc's own list (refcount 2): the ones
 * pythonfmu's findClass leaks. With release, those not in `keep` (found before the call) are released. */
static int mro_orphans(const char *module, PyObject **keep, int n_keep, int release)
{
    int found = 0;
    PyObject *mod = py.ImportModule(module);
    PyObject *cls = mod ? py.GetAttrString(mod, CT_CLASS) : NULL;
    PyObject *mro = cls ? py.GetAttrString(cls, "__mro__") : NULL;
    PyObject *mro_list = mro ? py.SequenceList(mro) : NULL;
    PyObject *gc = mro_list ? py.ImportModule("gc") : NULL;
    PyObject *objects = gc ? py.CallMethod(gc, "get_objects", NULL) : NULL;
    Py_ssize_t n = mro_list ? py.ListSize(mro_list) : 0;
    for (Py_ssize_t i = 0; objects && i < py.ListSize(objects); i++) {
        PyObject *o = py.ListGetItem(objects, i);
        if (Py_TYPE(o) != py.ListType || o == mro_list || Py_REFCNT(o) != 2 || py.ListSize(o) != n ||
            py.ObjectRichCompareBool(o, mro_list, Py_EQ) != 1)
            continue;
        int kept = 0;
        for (int k = 0; k < n_keep; k++) kept |= keep[k] == o;
        if (release && !kept) py.DecRef(o);          /* freed with `objects` */
        else if (!release && found < 16) keep[found++] = o;
    }
    PyObject *refs[] = {objects, gc, mro_list, mro, cls, mod};
    for (size_t k = 0; k < sizeof refs / sizeof refs[0]; k++) if (refs[k]) py.DecRef(refs[k]);
    py.ErrClear();
    return found;
}

/* After it: drop the sys.path entry it added with a leaked reference (ours stays further down), and
 * the leaked __mro__ list. */
static void after_instantiate(Py_ssize_t before, const char *resources, const char *module, PyObject **keep,
                              int n_keep)
{
    PyGILState_STATE gil = py.GILEnsure();
    mro_orphans(module, keep, n_keep, 1);
    PyObject *path = py.SysGetObject("path");
    if (path && py.ListSize(path) == before + 1) {
        PyObject *first = py.ListGetItem(path, 0);
        const char *text = first ? py.UnicodeAsUTF8(first) : NULL;
        if (text && strcmp(text, resources) == 0 && Py_REFCNT(first) == 2) {
            py.IncRef(first);
            py.SequenceDelItem(path, 0);
            py.DecRef(first);            /* the list's reference */
            py.DecRef(first);            /* the one pythonfmu leaked */
        }
    }
    py.ErrClear();
    py.GILRelease(gil);
}

/* ---- the FMI functions -------------------------------------------------------------------------- */
EXPORT const char *fmi2GetTypesPlatform(void) { return "default"; }
EXPORT const char *fmi2GetVersion(void) { return "2.0"; }

EXPORT fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                                     fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                                     fmi2Boolean visible, fmi2Boolean loggingOn)
{
    if (ensure_loaded() != 0) {
        host_log(functions, instanceName, fmi2Error, "%s", load_error);
        return NULL;
    }
    if (fmuType != fmi2CoSimulation) {
        host_log(functions, instanceName, fmi2Error, "CableTow is a co-simulation FMU (no model exchange)");
        return NULL;
    }
    char resources[4096] = "";
    if (fmuResourceLocation && *fmuResourceLocation) uri_to_path(fmuResourceLocation, resources, sizeof resources);
    if (!is_dir(resources)) {            /* none or unusable: this binary's ../../resources */
        char fallback[4200];
        snprintf(fallback, sizeof fallback, "%s/../../resources", own_dir);
        char *real = realpath(fallback, NULL);
        if (!real || !is_dir(real)) {
            host_log(functions, instanceName, fmi2Error, "resource location %s is not a folder",
                     fmuResourceLocation ? fmuResourceLocation : "(null)");
            free(real);
            return NULL;
        }
        snprintf(resources, sizeof resources, "%s", real);
        free(real);
    }
    if (strstr(resources, "%20")) {      /* pythonfmu would turn it into a space */
        host_log(functions, instanceName, fmi2Error, "unpack folder %s: a literal \"%%20\" in the path is not supported", resources);
        return NULL;
    }
    Shim *s = calloc(1, sizeof *s);
    if (!s) return NULL;
    if (functions) s->host = *functions;
    s->mine = s->host;
    s->mine.logger = shim_logger;
    s->mine.componentEnvironment = s;
    s->logging_on = loggingOn;
    s->name = strdup(instanceName ? instanceName : "CableTow");

    char module[256];
    PyObject *keep[16];
    int n_keep = 0;
    Py_ssize_t n = before_instantiate(functions, instanceName, resources, module, sizeof module, keep, &n_keep);
    if (n < 0) { free(s->name); free(s); return NULL; }
    fmi2Component (*inst)(fmi2String, fmi2Type, fmi2String, fmi2String, const fmi2CallbackFunctions *,
                          fmi2Boolean, fmi2Boolean) = inner_fmi2Instantiate;
    /* pythonfmu always logs (its own filter would drop errors when logging is off); we filter above */
    s->inner = inst(instanceName, fmuType, fmuGUID, resources, &s->mine, visible, fmi2True);
    after_instantiate(n, resources, module, keep, n_keep);
    if (!s->inner) { free(s->name); free(s); return NULL; }
    return s;
}

EXPORT void fmi2FreeInstance(fmi2Component c)
{
    Shim *s = c;
    if (!s) return;
    ((void (*)(fmi2Component))inner_fmi2FreeInstance)(s->inner);
    clear_categories(s);
    free(s->name);
    free(s);
}

EXPORT fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                                      const fmi2String categories[])
{
    Shim *s = c;                             /* pythonfmu keeps logging everything to us: we filter */
    if (!s) return fmi2Error;
    clear_categories(s);
    s->logging_on = loggingOn;
    if (nCategories > 0 && categories) {
        s->categories = calloc(nCategories, sizeof *s->categories);
        if (!s->categories) return fmi2Error;
        for (size_t i = 0; i < nCategories; i++) s->categories[i] = strdup(categories[i] ? categories[i] : "");
        s->n_categories = nCategories;
    }
    return fmi2OK;
}

EXPORT fmi2Status fmi2GetBooleanStatus(fmi2Component c, fmi2StatusKind kind, fmi2Boolean *value)
{
    Shim *s = c;
    if (kind == fmi2Terminated) { *value = fmi2False; return fmi2OK; }   /* a Discard is not a stop */
    s->worst = fmi2OK;
    return merge(s, ((fmi2Status (*)(fmi2Component, fmi2StatusKind, fmi2Boolean *))inner_fmi2GetBooleanStatus)(s->inner, kind, value));
}

/* Forwarders: reset the worst logged status, call pythonfmu, merge. */
#define FORWARD(name, params, args)                                                                    \
    EXPORT fmi2Status name params                                                                      \
    {                                                                                                  \
        Shim *s = c;                                                                                   \
        if (!s) return fmi2Error;                                                                      \
        s->worst = fmi2OK;                                                                             \
        return merge(s, ((fmi2Status(*) params)inner_##name) args);                                    \
    }

FORWARD(fmi2SetupExperiment, (fmi2Component c, fmi2Boolean tt, fmi2Real tol, fmi2Real t0, fmi2Boolean st, fmi2Real t1),
        (s->inner, tt, tol, t0, st, t1))
FORWARD(fmi2EnterInitializationMode, (fmi2Component c), (s->inner))
FORWARD(fmi2ExitInitializationMode, (fmi2Component c), (s->inner))
FORWARD(fmi2Terminate, (fmi2Component c), (s->inner))
FORWARD(fmi2Reset, (fmi2Component c), (s->inner))
FORWARD(fmi2GetReal, (fmi2Component c, const fmi2ValueReference *vr, size_t n, fmi2Real *v), (s->inner, vr, n, v))
FORWARD(fmi2GetInteger, (fmi2Component c, const fmi2ValueReference *vr, size_t n, fmi2Integer *v), (s->inner, vr, n, v))
FORWARD(fmi2GetBoolean, (fmi2Component c, const fmi2ValueReference *vr, size_t n, fmi2Boolean *v), (s->inner, vr, n, v))
FORWARD(fmi2GetString, (fmi2Component c, const fmi2ValueReference *vr, size_t n, fmi2String *v), (s->inner, vr, n, v))
FORWARD(fmi2SetReal, (fmi2Component c, const fmi2ValueReference *vr, size_t n, const fmi2Real *v), (s->inner, vr, n, v))
FORWARD(fmi2SetInteger, (fmi2Component c, const fmi2ValueReference *vr, size_t n, const fmi2Integer *v), (s->inner, vr, n, v))
FORWARD(fmi2SetBoolean, (fmi2Component c, const fmi2ValueReference *vr, size_t n, const fmi2Boolean *v), (s->inner, vr, n, v))
FORWARD(fmi2SetString, (fmi2Component c, const fmi2ValueReference *vr, size_t n, const fmi2String *v), (s->inner, vr, n, v))
FORWARD(fmi2GetFMUstate, (fmi2Component c, fmi2FMUstate *st), (s->inner, st))
FORWARD(fmi2SetFMUstate, (fmi2Component c, fmi2FMUstate st), (s->inner, st))
FORWARD(fmi2FreeFMUstate, (fmi2Component c, fmi2FMUstate *st), (s->inner, st))
FORWARD(fmi2SerializedFMUstateSize, (fmi2Component c, fmi2FMUstate st, size_t *size), (s->inner, st, size))
FORWARD(fmi2SerializeFMUstate, (fmi2Component c, fmi2FMUstate st, fmi2Byte *b, size_t size), (s->inner, st, b, size))
FORWARD(fmi2DeSerializeFMUstate, (fmi2Component c, const fmi2Byte *b, size_t size, fmi2FMUstate *st), (s->inner, b, size, st))
FORWARD(fmi2GetDirectionalDerivative, (fmi2Component c, const fmi2ValueReference *u, size_t nu, const fmi2ValueReference *z,
                                       size_t nz, const fmi2Real *dv, fmi2Real *dz), (s->inner, u, nu, z, nz, dv, dz))
FORWARD(fmi2GetRealOutputDerivatives, (fmi2Component c, const fmi2ValueReference *vr, size_t n, const fmi2Integer *order,
                                       fmi2Real *v), (s->inner, vr, n, order, v))
FORWARD(fmi2DoStep, (fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean nsp), (s->inner, t, h, nsp))
FORWARD(fmi2CancelStep, (fmi2Component c), (s->inner))
FORWARD(fmi2GetStatus, (fmi2Component c, fmi2StatusKind k, fmi2Status *v), (s->inner, k, v))
FORWARD(fmi2GetRealStatus, (fmi2Component c, fmi2StatusKind k, fmi2Real *v), (s->inner, k, v))
FORWARD(fmi2GetIntegerStatus, (fmi2Component c, fmi2StatusKind k, fmi2Integer *v), (s->inner, k, v))
FORWARD(fmi2GetStringStatus, (fmi2Component c, fmi2StatusKind k, fmi2String *v), (s->inner, k, v))

/* ---- input derivatives ------------------------------------------------------------------------ */
static const struct { fmi2ValueReference input, derivative; } input_derivatives[] = {
    CT_INPUT_DERIVATIVES {0u, 0u}                     /* the last entry only ends the list */
};
#define N_INPUT_DERIVATIVES (sizeof input_derivatives / sizeof input_derivatives[0] - 1)

/* First derivatives of continuous real inputs, valid for the next fmi2DoStep: each becomes an fmi2SetReal of
 * the input's derivative local. Nothing is set unless every entry is an order-1 derivative of such an input. */
EXPORT fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                              const fmi2Integer order[], const fmi2Real value[])
{
    Shim *s = c;
    if (!s) return fmi2Error;
    s->worst = fmi2OK;
    if (N_INPUT_DERIVATIVES == 0)
        return merge(s, ((fmi2Status (*)(fmi2Component, const fmi2ValueReference *, size_t, const fmi2Integer *,
                                          const fmi2Real *))inner_fmi2SetRealInputDerivatives)(s->inner, vr, n, order, value));
    if (n == 0) return fmi2OK;
    if (!vr || !order || !value) {
        host_log(&s->host, s->name, fmi2Error, "fmi2SetRealInputDerivatives: NULL argument");
        return fmi2Error;
    }
    fmi2ValueReference *target = malloc(n * sizeof *target);
    if (!target) return fmi2Error;
    for (size_t i = 0; i < n; i++) {
        size_t k = 0;
        while (k < N_INPUT_DERIVATIVES && input_derivatives[k].input != vr[i]) k++;
        if (k == N_INPUT_DERIVATIVES || order[i] != 1) {
            host_log(&s->host, s->name, fmi2Error, "fmi2SetRealInputDerivatives: %s (value reference %u, order %d); "
                     "refused, nothing set", k == N_INPUT_DERIVATIVES ? "not a continuous real input"
                     : "only first derivatives (order 1) are interpolated", vr[i], (int)order[i]);
            free(target);
            return fmi2Error;
        }
        target[i] = input_derivatives[k].derivative;
    }
    fmi2Status st = ((fmi2Status (*)(fmi2Component, const fmi2ValueReference *, size_t, const fmi2Real *))
                     inner_fmi2SetReal)(s->inner, target, n, value);
    free(target);
    return merge(s, st);
}
