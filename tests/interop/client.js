// A node-opcua client against loopdoctor's plant-server (the interoperability tests).
// usage: node client.js CONFIG.json  — prints one JSON object with what happened.
"use strict";
const fs = require("fs");
const path = require("path");
const {
    OPCUAClient, OPCUACertificateManager, MessageSecurityMode, SecurityPolicy,
    AttributeIds, DataType, UserTokenType, StatusCodes,
} = require("node-opcua");

async function main() {
    const cfg = JSON.parse(fs.readFileSync(process.argv[2], "utf8"));
    const out = { stage: "start" };
    const certificateManager = new OPCUACertificateManager({
        rootFolder: cfg.pki, automaticallyAcceptUnknownCertificate: true,
    });
    const secure = cfg.mode === "secure";
    const client = OPCUAClient.create({
        applicationName: "node-opcua interop", applicationUri: cfg.application_uri,
        securityMode: secure ? MessageSecurityMode.SignAndEncrypt : MessageSecurityMode.None,
        securityPolicy: secure ? SecurityPolicy.Basic256Sha256 : SecurityPolicy.None,
        certificateFile: cfg.cert, privateKeyFile: cfg.key,
        clientCertificateManager: certificateManager,
        endpointMustExist: false, connectionStrategy: { maxRetry: 0, initialDelay: 100 },
        requestedSessionTimeout: 30000,
    });
    try {
        out.stage = "connect";
        await client.connect(cfg.endpoint);
        out.stage = "session";
        const session = await client.createSession({
            type: UserTokenType.UserName, userName: cfg.user, password: cfg.password,
        });
        out.stage = "browse";
        const browsed = await session.browse(cfg.folder);
        out.browse = browsed.references.map((r) => r.browseName.name).sort();
        out.stage = "read";
        const dv = await session.read({ nodeId: cfg.pv, attributeId: AttributeIds.Value });
        out.pv = { value: dv.value.value, type: DataType[dv.value.dataType],
                   status: dv.statusCode.name,
                   source_time: dv.sourceTimestamp ? dv.sourceTimestamp.toISOString() : null };
        out.stage = "write";
        const st = await session.write({ nodeId: cfg.op, attributeId: AttributeIds.Value,
            value: { value: { dataType: DataType.Double, value: cfg.write_op } } });
        out.write = st.name;
        const bad = await session.write({ nodeId: cfg.op, attributeId: AttributeIds.Value,
            value: { value: { dataType: DataType.String, value: "fifty" } } });
        out.write_string = bad.name;
        const back = await session.read({ nodeId: cfg.op, attributeId: AttributeIds.Value });
        out.op = back.value.value;
        out.stage = "done";
        await session.close();
    } catch (err) {
        out.error = String(err && err.message ? err.message : err);
    } finally {
        try { await client.disconnect(); } catch (e) { /* closed already */ }
    }
    process.stdout.write(JSON.stringify(out) + "\n");
}
main().then(() => process.exit(0), (e) => { console.error(e); process.exit(1); });
