/* Minimal FMI 2.0 co-simulation host in C for CableTow.fmu (or any FMI 2.0 CS FMU).
 *
 * Build:  cc -O2 -o cabletow_host cabletow_host.c -ldl
 * Run:    unzip CableTow.fmu -d CableTow
 *         env -i ./cabletow_host [--cycles N] CableTow '{guid}' STEPS H [VR=VALUE...] -- [VR_OUT...]
 * e.g.    env -i ./cabletow_host CableTow "$GUID" 100 0.1 28=1.543 -- 32 43
 *
 * Holds the given real inputs (value reference = value) over the run, does `steps` steps of `h`
 * seconds from t = 0 and prints a CSV line "t,out1,out2,..." after initialisation and after each step.
 * With --cycles N it loads the binary, runs, frees the instance and unloads the binary (dlclose) N
 * times (the CSV of every cycle is printed). It passes the resource location as a percent-encoded
 * file URI, and returns from main (normal exit: atexit handlers and library destructors run).
 * No environment is needed: the FMU's own binary loads the Python runtime it was built with.
 */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef void *fmi2Component;
typedef void *fmi2ComponentEnvironment;
typedef unsigned int fmi2ValueReference;
typedef double fmi2Real;
typedef int fmi2Boolean;
typedef enum { fmi2OK, fmi2Warning, fmi2Discard, fmi2Error, fmi2Fatal, fmi2Pending } fmi2Status;
typedef enum { fmi2ModelExchange, fmi2CoSimulation } fmi2Type;

typedef struct {
    void (*logger)(fmi2ComponentEnvironment, const char *, fmi2Status, const char *, const char *, ...);
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(fmi2ComponentEnvironment, fmi2Status);
    fmi2ComponentEnvironment componentEnvironment;
} fmi2CallbackFunctions;

static void logger(fmi2ComponentEnvironment env, const char *name, fmi2Status status, const char *category,
                   const char *message, ...)
{
    va_list args;
    (void)env;
    va_start(args, message);
    fprintf(stderr, "[%s %s status=%d] ", name, category, (int)status);
    vfprintf(stderr, message, args);
    fputc('\n', stderr);
    va_end(args);
}

static void *sym(void *lib, const char *name)
{
    void *f = dlsym(lib, name);
    if (!f) {
        fprintf(stderr, "missing symbol %s\n", name);
        exit(2);
    }
    return f;
}

/* file:// URI of an absolute path, percent-encoding everything but unreserved characters and '/'. */
static void file_uri(const char *path, char *out, size_t size)
{
    static const char hex[] = "0123456789ABCDEF";
    size_t k = (size_t)snprintf(out, size, "file://");
    for (const unsigned char *p = (const unsigned char *)path; *p && k + 4 < size; p++) {
        if ((*p >= 'a' && *p <= 'z') || (*p >= 'A' && *p <= 'Z') || (*p >= '0' && *p <= '9') ||
            strchr("-._~/", *p)) {
            out[k++] = (char)*p;
        } else {
            out[k++] = '%';
            out[k++] = hex[*p >> 4];
            out[k++] = hex[*p & 15];
        }
    }
    out[k] = '\0';
}

static int run_once(const char *dir, const char *guid, int steps, double h, const fmi2ValueReference *in_vr,
                    const fmi2Real *in_val, size_t n_in, const fmi2ValueReference *out_vr, size_t n_out);

int main(int argc, char **argv)
{
    int cycles = 1;
    if (argc > 2 && strcmp(argv[1], "--cycles") == 0) {
        cycles = atoi(argv[2]);
        argv += 2;
        argc -= 2;
    }
    if (argc < 5) {
        fprintf(stderr, "usage: %s [--cycles N] FMU_DIR GUID STEPS H [VR=VALUE...] -- [VR_OUT...]\n", argv[0]);
        return 2;
    }
    const char *dir = argv[1], *guid = argv[2];
    int steps = atoi(argv[3]);
    double h = atof(argv[4]);
    fmi2ValueReference in_vr[64], out_vr[64];
    fmi2Real in_val[64];
    size_t n_in = 0, n_out = 0;
    int outputs = 0;
    for (int i = 5; i < argc && n_in < 64 && n_out < 64; i++) {
        if (strcmp(argv[i], "--") == 0) { outputs = 1; continue; }
        if (outputs) { out_vr[n_out++] = (fmi2ValueReference)atoi(argv[i]); continue; }
        char *eq = strchr(argv[i], '=');
        if (!eq) { fprintf(stderr, "input must be VR=VALUE: %s\n", argv[i]); return 2; }
        in_vr[n_in] = (fmi2ValueReference)atoi(argv[i]);
        in_val[n_in++] = atof(eq + 1);
    }
    for (int cycle = 0; cycle < cycles; cycle++) {
        int rc = run_once(dir, guid, steps, h, in_vr, in_val, n_in, out_vr, n_out);
        if (rc != 0) return rc;
    }
    return 0;   /* a normal exit */
}

static int run_once(const char *dir, const char *guid, int steps, double h, const fmi2ValueReference *in_vr,
                    const fmi2Real *in_val, size_t n_in, const fmi2ValueReference *out_vr, size_t n_out)
{
    fmi2Real out_val[64];
    char path[4096], resources[4200], uri[12800];
    snprintf(path, sizeof path, "%s/binaries/linux64/CableTow.so", dir);
    void *lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!lib) { fprintf(stderr, "dlopen failed: %s\n", dlerror()); return 2; }
    char *real_dir = realpath(dir, NULL);
    snprintf(resources, sizeof resources, "%s/resources", real_dir);
    free(real_dir);
    file_uri(resources, uri, sizeof uri);

    fmi2Component (*instantiate)(const char *, fmi2Type, const char *, const char *,
                                 const fmi2CallbackFunctions *, fmi2Boolean, fmi2Boolean) =
        sym(lib, "fmi2Instantiate");
    fmi2Status (*setup)(fmi2Component, fmi2Boolean, fmi2Real, fmi2Real, fmi2Boolean, fmi2Real) =
        sym(lib, "fmi2SetupExperiment");
    fmi2Status (*enter_init)(fmi2Component) = sym(lib, "fmi2EnterInitializationMode");
    fmi2Status (*exit_init)(fmi2Component) = sym(lib, "fmi2ExitInitializationMode");
    fmi2Status (*set_real)(fmi2Component, const fmi2ValueReference *, size_t, const fmi2Real *) =
        sym(lib, "fmi2SetReal");
    fmi2Status (*get_real)(fmi2Component, const fmi2ValueReference *, size_t, fmi2Real *) =
        sym(lib, "fmi2GetReal");
    fmi2Status (*do_step)(fmi2Component, fmi2Real, fmi2Real, fmi2Boolean) = sym(lib, "fmi2DoStep");
    fmi2Status (*terminate)(fmi2Component) = sym(lib, "fmi2Terminate");
    void (*free_instance)(fmi2Component) = sym(lib, "fmi2FreeInstance");

    fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};
    fmi2Component c = instantiate("c_host", fmi2CoSimulation, guid, uri, &callbacks, 0, 1);
    if (!c) { fprintf(stderr, "fmi2Instantiate failed\n"); return 1; }
    if (setup(c, 0, 0.0, 0.0, 0, 0.0) > fmi2Warning || enter_init(c) > fmi2Warning ||
        set_real(c, in_vr, n_in, in_val) > fmi2Warning || exit_init(c) > fmi2Warning) {
        fprintf(stderr, "initialisation failed\n");
        return 1;
    }
    double t = 0.0;
    for (int k = 0; k <= steps; k++) {
        if (k > 0) {
            if (do_step(c, t, h, 1) != fmi2OK) { fprintf(stderr, "fmi2DoStep failed at t = %g\n", t); return 1; }
            t = k * h;  /* from the step counter: no drift */
        }
        if (get_real(c, out_vr, n_out, out_val) > fmi2Warning) { fprintf(stderr, "fmi2GetReal failed\n"); return 1; }
        printf("%.17g", t);
        for (size_t i = 0; i < n_out; i++) printf(",%.17g", out_val[i]);
        printf("\n");
    }
    if (terminate(c) > fmi2Warning) { fprintf(stderr, "fmi2Terminate failed\n"); return 1; }
    free_instance(c);
    if (dlclose(lib) != 0) { fprintf(stderr, "dlclose failed: %s\n", dlerror()); return 1; }
    return 0;
}
