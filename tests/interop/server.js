// A node-opcua server with a simulated loop: the plant of the interoperability tests.
// usage: node server.js CONFIG.json — prints "ready <endpoint>" once it serves.
//
// The process is first order with dead time, sampled exactly (zero-order hold):
//   x(k+1) = a·x(k) + K·(1 − a)·(u(k − d) − u0),  y(k) = bias + K·u0 + x(k) + e(k),
// a = exp(−h/T), d = L/h samples, e white measurement noise (seeded); every h/speed s of wall time the server takes the
// last OP written (the loop in manual) or the output of its own PI controller
// (Loop1.Controller.Mode = "auto"), advances one sample and publishes PV with a
// new source timestamp. Controller nodes K, Ti, Td, b, Mode let a client hand the
// loop over to the "plant's" controller.
"use strict";
const fs = require("fs");
const {
    OPCUAServer, OPCUACertificateManager, MessageSecurityMode, SecurityPolicy,
    Variant, DataType, StatusCodes, DataValue,
} = require("node-opcua");

function gaussian(rand) {
    const u = 1 - rand(), v = rand();
    return Math.sqrt(-2 * Math.log(u)) * Math.cos(2 * Math.PI * v);
}

function mulberry32(seed) {
    return function () {
        seed |= 0; seed = (seed + 0x6d2b79f5) | 0;
        let t = Math.imul(seed ^ (seed >>> 15), 1 | seed);
        t = (t + Math.imul(t ^ (t >>> 7), 61 | t)) ^ t;
        return ((t ^ (t >>> 14)) >>> 0) / 4294967296;
    };
}

async function main() {
    const cfg = JSON.parse(fs.readFileSync(process.argv[2], "utf8"));
    const p = cfg.process;  // {gain, time_constant, dead_time, bias, noise_std, u0, seed}
    const h = cfg.sample_time;
    const a = Math.exp(-h / p.time_constant);
    const d = Math.round(p.dead_time / h);
    const rand = mulberry32(p.seed || 1);
    const queue = new Array(d).fill(p.u0);
    let x = 0.0;  // deviation of the noise-free output from bias + gain·u0
    let op = p.u0;
    const pid = { K: 0.0, Ti: 0.0, Td: 0.0, b: 1.0, Mode: "manual", SP: NaN, I: 0.0 };
    let y = p.bias + p.gain * p.u0;

    const certificateManager = new OPCUACertificateManager({
        rootFolder: cfg.pki, automaticallyAcceptUnknownCertificate: false,
    });
    await certificateManager.initialize();
    for (const der of cfg.trusted || []) {
        await certificateManager.trustCertificate(fs.readFileSync(der));
    }
    const server = new OPCUAServer({
        port: cfg.port, hostname: "127.0.0.1",
        serverInfo: { applicationUri: cfg.application_uri, productUri: "loopdoctor-interop" },
        certificateFile: cfg.cert, privateKeyFile: cfg.key,
        serverCertificateManager: certificateManager,
        securityModes: [MessageSecurityMode.SignAndEncrypt, MessageSecurityMode.Sign],
        securityPolicies: [SecurityPolicy.Basic256Sha256],
        allowAnonymous: false,
        userManager: { isValidUser: (user, password) => user === cfg.user && password === cfg.password },
    });
    await server.initialize();
    const ns = server.engine.addressSpace.getOwnNamespace();
    const folder = ns.addObject({ organizedBy: server.engine.addressSpace.rootFolder.objects,
                                  browseName: "Loop1", nodeId: "s=Loop1" });
    const pv = ns.addVariable({ componentOf: folder, browseName: "PV", nodeId: "s=Loop1.PV",
                                dataType: "Double", accessLevel: "CurrentRead",
                                userAccessLevel: "CurrentRead" });
    const opNode = ns.addVariable({
        componentOf: folder, browseName: "OP", nodeId: "s=Loop1.OP", dataType: "Double",
        accessLevel: "CurrentRead | CurrentWrite", userAccessLevel: "CurrentRead | CurrentWrite",
        minimumSamplingInterval: 50,
        value: {
            get: () => new Variant({ dataType: DataType.Double, value: op }),
            set: (variant) => {
                if (variant.dataType !== DataType.Double || !Number.isFinite(variant.value)) {
                    return StatusCodes.BadTypeMismatch;
                }
                if (pid.Mode === "manual") op = variant.value;
                return StatusCodes.Good;
            },
        },
    });
    const ctl = ns.addObject({ componentOf: folder, browseName: "Controller", nodeId: "s=Loop1.Controller" });
    for (const name of ["K", "Ti", "Td", "b", "SP"]) {
        ns.addVariable({
            componentOf: ctl, browseName: name, nodeId: `s=Loop1.Controller.${name}`,
            dataType: "Double", accessLevel: "CurrentRead | CurrentWrite",
            userAccessLevel: "CurrentRead | CurrentWrite", minimumSamplingInterval: 50,
            value: {
                get: () => new Variant({ dataType: DataType.Double, value: pid[name] }),
                set: (variant) => {
                    if (variant.dataType !== DataType.Double || !Number.isFinite(variant.value)) {
                        return StatusCodes.BadTypeMismatch;
                    }
                    pid[name] = variant.value;
                    return StatusCodes.Good;
                },
            },
        });
    }
    ns.addVariable({
        componentOf: ctl, browseName: "Mode", nodeId: "s=Loop1.Controller.Mode", dataType: "String",
        accessLevel: "CurrentRead | CurrentWrite", userAccessLevel: "CurrentRead | CurrentWrite",
        minimumSamplingInterval: 50,
        value: {
            get: () => new Variant({ dataType: DataType.String, value: pid.Mode }),
            set: (variant) => {
                if (variant.value !== "auto" && variant.value !== "manual") return StatusCodes.BadOutOfRange;
                if (variant.value === "auto" && pid.Mode !== "auto") {
                    // bumpless: the integral takes the present output
                    const sp = Number.isFinite(pid.SP) ? pid.SP : y;
                    pid.I = op - pid.K * (pid.b * sp - y);
                }
                pid.Mode = variant.value;
                return StatusCodes.Good;
            },
        },
    });
    await server.start();

    let last = 0;
    const publish = () => {
        let stamp = new Date();
        if (stamp.getTime() <= last) stamp = new Date(last + 1);
        last = stamp.getTime();
        pv.setValueFromSource(new Variant({ dataType: DataType.Double, value: y }),
                              StatusCodes.Good, stamp);
    };
    publish();
    const step = () => {
        if (pid.Mode === "auto") {  // a PI on the plant's side, in the loop file's form (Td unused)
            const sp = Number.isFinite(pid.SP) ? pid.SP : y;
            const e = sp - y;
            let u = pid.K * (pid.b * sp - y) + pid.I;
            u = Math.min(100, Math.max(0, u));
            if (pid.Ti > 0) pid.I += pid.K * h / pid.Ti * e;
            op = u;
        }
        queue.push(op);
        const delayed = queue.shift();
        x = a * x + p.gain * (1 - a) * (delayed - p.u0);
        y = p.bias + p.gain * p.u0 + x + p.noise_std * gaussian(rand);
        publish();
    };
    setInterval(step, (h / cfg.speed) * 1000);
    process.stdout.write(`ready ${server.getEndpointUrl()}\n`);
    const stop = async () => { await server.shutdown(100); process.exit(0); };
    process.on("SIGTERM", stop);
    process.on("SIGINT", stop);
}
main().catch((e) => { console.error(e); process.exit(1); });
