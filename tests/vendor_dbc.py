"""A small J1939 DBC written the way vendors ship them (CSS Electronics' J1939 demo DBC,
Vector's J1939 template): identifiers with the 0x80000000 extended flag and source
address 0xFE, the standard's signal names (``EngineSpeed``, not the project's
``EngSpeed``), ``SPN`` signal attributes with a default of 0, VFrameFormat J1939PG,
comments and value tables.  Written for these tests, not copied from a vendor's file.
"""

from __future__ import annotations

from pathlib import Path

VENDOR_J1939_DBC = '''VERSION ""


NS_ :
\tNS_DESC_
\tCM_
\tBA_DEF_
\tBA_
\tVAL_
\tBA_DEF_DEF_

BS_:

BU_:


BO_ 2364540158 EEC1: 8 Vector__XXX
 SG_ EngineTorqueMode : 0|4@1+ (1,0) [0|15] "" Vector__XXX
 SG_ ActualEnginePercentTorque : 16|8@1+ (1,-125) [-125|125] "%" Vector__XXX
 SG_ EngineSpeed : 24|16@1+ (0.125,0) [0|8031.875] "rpm" Vector__XXX
 SG_ SourceAddressOfControllingDevice : 40|8@1+ (1,0) [0|255] "" Vector__XXX

BO_ 2566801662 WBSD: 8 Vector__XXX
 SG_ WheelBasedSpeed : 0|16@1+ (0.001,0) [0|64.255] "m/s" Vector__XXX
 SG_ WheelBasedDistance : 16|32@1+ (0.001,0) [0|4211081.215] "m" Vector__XXX
 SG_ MachineDirection : 56|2@1+ (1,0) [0|3] "" Vector__XXX

BO_ 2566844926 CCVS1: 8 Vector__XXX
 SG_ WheelBasedVehicleSpeed : 8|16@1+ (0.00390625,0) [0|250.996] "km/h" Vector__XXX


CM_ BO_ 2364540158 "Electronic Engine Controller 1";
CM_ SG_ 2364540158 EngineSpeed "Actual engine speed which is calculated over a minimum crankshaft angle of 720 degrees divided by the number of cylinders.";
CM_ SG_ 2364540158 ActualEnginePercentTorque "The calculated output torque of the engine.";
CM_ BO_ 2566801662 "Wheel-based Speed and Distance";
CM_ BO_ 2566844926 "Cruise Control/Vehicle Speed 1";
BA_DEF_ SG_  "SPN" INT 0 524287;
BA_DEF_ BO_  "VFrameFormat" ENUM  "StandardCAN","ExtendedCAN","reserved","J1939PG";
BA_DEF_  "DatabaseVersion" STRING ;
BA_DEF_  "BusType" STRING ;
BA_DEF_  "ProtocolType" STRING ;
BA_DEF_  "DatabaseCompiler" STRING ;
BA_DEF_DEF_  "SPN" 0;
BA_DEF_DEF_  "VFrameFormat" "J1939PG";
BA_DEF_DEF_  "DatabaseVersion" "DEMO";
BA_DEF_DEF_  "BusType" "";
BA_DEF_DEF_  "ProtocolType" "";
BA_DEF_DEF_  "DatabaseCompiler" "";
BA_ "ProtocolType" "J1939";
BA_ "BusType" "CAN";
BA_ "DatabaseCompiler" "A VENDOR";
BA_ "DatabaseVersion" "1.0.0";
BA_ "VFrameFormat" BO_ 2364540158 3;
BA_ "VFrameFormat" BO_ 2566801662 3;
BA_ "VFrameFormat" BO_ 2566844926 3;
BA_ "SPN" SG_ 2364540158 EngineTorqueMode 899;
BA_ "SPN" SG_ 2364540158 ActualEnginePercentTorque 513;
BA_ "SPN" SG_ 2364540158 EngineSpeed 190;
BA_ "SPN" SG_ 2364540158 SourceAddressOfControllingDevice 1483;
BA_ "SPN" SG_ 2566801662 WheelBasedSpeed 1862;
BA_ "SPN" SG_ 2566801662 WheelBasedDistance 1863;
BA_ "SPN" SG_ 2566801662 MachineDirection 1864;
BA_ "SPN" SG_ 2566844926 WheelBasedVehicleSpeed 84;
VAL_ 2364540158 EngineTorqueMode 15 "Not available" 1 "Accelerator pedal/operator selection" 0 "Low idle governor/no request" ;
VAL_ 2566801662 MachineDirection 3 "Not available" 2 "Error" 1 "Forward" 0 "Reverse" ;
'''


def write_vendor_dbc(folder: Path, name: str = "vendor_j1939.dbc", text: str = VENDOR_J1939_DBC) -> Path:
    """Write the vendor-style DBC (or ``text``) into ``folder``; return its path."""
    p = Path(folder) / name
    p.write_text(text, encoding="cp1252")
    return p
